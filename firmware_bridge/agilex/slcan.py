"""Reading SLCAN (Lawicel ASCII) frames from an adapter's serial descriptor in bulk.

python-can's `slcan` bus reads one byte per system call; with busy Python threads beside the host each call waits
for the GIL, feedback falls behind and goes stale. This reader takes whatever is buffered in one `os.read` and splits
it into lines; a line that is not a valid frame is reported as an error (a bad frame and a link fault for the bridge).
Transmit acknowledgements (`z`, `Z`) and empty lines are skipped.
"""

from __future__ import annotations

import os
import select
import time

import can


def parse_line(line: bytes) -> can.Message | None:
    """One SLCAN line (without its terminator) as a classic CAN frame; None for acks; ValueError when malformed.
    CAN-FD lines (`d`, `D`, `b`, `B`) are returned with `is_fd` set so that the bridge counts them as bad frames."""
    if not line or line[:1] in (b"z", b"Z"):
        return None
    kind = chr(line[0])
    if kind not in "tTrRdDbB":
        raise ValueError(f"unknown SLCAN line {line[:24]!r}")
    n = 4 if kind in "trdb" else 9
    try:
        text = line.decode("ascii")
        can_id = int(text[1:n], 16)
        dlc = int(text[n], 16)
    except (UnicodeDecodeError, ValueError, IndexError) as exc:
        raise ValueError(f"malformed SLCAN line {line[:24]!r}: {exc}") from None
    fd = kind in "dDbB"
    size = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)[dlc] if fd else dlc
    if not fd and dlc > 8:
        raise ValueError(f"malformed SLCAN line {line[:24]!r}: DLC {dlc} > 8")
    remote = kind in "rR"
    hex_data = text[n + 1 :]
    if remote:
        data = b""
    else:
        if len(hex_data) != 2 * size:
            raise ValueError(f"malformed SLCAN line {line[:24]!r}: {len(hex_data) // 2} data bytes for DLC {dlc}")
        data = bytes.fromhex(hex_data)
    return can.Message(arbitration_id=can_id, data=data, dlc=size, is_extended_id=kind in "TRDB",
                       is_remote_frame=remote, is_fd=fd, timestamp=time.monotonic())  # fmt: skip


class SlcanReader:
    """Bulk line reader over a non-blocking descriptor; `poll()` returns frames and errors in arrival order."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self._buf = bytearray()

    def poll(self, timeout_s: float) -> list[can.Message | ValueError]:
        r, _, _ = select.select([self.fd], [], [], timeout_s)
        if not r:
            return []
        try:
            chunk = os.read(self.fd, 4096)
        except BlockingIOError:
            return []
        if not chunk:
            raise OSError("the SLCAN adapter's port closed")
        self._buf.extend(chunk)
        out: list[can.Message | ValueError] = []
        while True:
            ends = [i for i in (self._buf.find(b"\r"), self._buf.find(b"\a")) if i >= 0]
            if not ends:
                break
            end = min(ends)
            line = bytes(self._buf[:end])
            bell = self._buf[end : end + 1] == b"\a"
            del self._buf[: end + 1]
            if bell:
                out.append(ValueError("the SLCAN adapter answered BELL (error)"))
                continue
            try:
                msg = parse_line(line)
            except ValueError as exc:
                out.append(exc)
                continue
            if msg is not None:
                out.append(msg)
        if len(self._buf) > 1024:  # no terminator in a kilobyte: garbage, resynchronise
            self._buf.clear()
            out.append(ValueError("SLCAN stream without line terminators"))
        return out
