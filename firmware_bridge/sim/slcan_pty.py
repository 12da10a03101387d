"""A simulated Lawicel/SLCAN USB-CAN adapter on a pty: the host opens the pty's slave end with python-can's `slcan`
interface, the simulated firmware reads and writes `can.Message`s here. This crosses a process boundary through
python-can's real serial code path, since this kernel has no SocketCAN."""

from __future__ import annotations

import errno
import logging
import os
import queue
import select
import threading
import time

import can

from firmware_bridge.sim.pty_pair import close_fds, open_raw_pty

log = logging.getLogger(__name__)


class SlcanPtyBus:
    """The adapter side of a pty pair: `slave_path` is the channel to give the host; `send`/`recv` like a bus."""

    def __init__(self) -> None:
        self.master_fd, self._slave_fd, self.slave_path = open_raw_pty()
        self._rx: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        self._buf = bytearray()
        self._lock = threading.Lock()
        self.is_open = False
        self.bad_lines = 0
        self.dropped_tx = 0
        self.commands: list[str] = []
        self._closed = False

    def _pump(self, timeout_s: float) -> None:
        r, _, _ = select.select([self.master_fd], [], [], max(timeout_s, 0.0))
        if not r:
            return
        try:
            data = os.read(self.master_fd, 4096)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno == errno.EIO:  # no slave open: nothing to read
                time.sleep(min(timeout_s, 0.01))
                return
            raise
        self._buf.extend(data)
        while b"\r" in self._buf:
            line, _, rest = bytes(self._buf).partition(b"\r")
            self._buf = bytearray(rest)
            self._line(line.decode("ascii", "replace"))

    def _line(self, line: str) -> None:
        if not line:
            return
        kind = line[0]
        if kind in "tT":
            try:
                n = 4 if kind == "t" else 9
                can_id = int(line[1:n], 16)
                dlc = int(line[n])
                data = bytes.fromhex(line[n + 1 : n + 1 + 2 * dlc])
                if len(data) != dlc:
                    raise ValueError("short data")
            except ValueError:
                self.bad_lines += 1
                self._reply(b"\a")
                return
            if self.is_open:
                msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=kind == "T", dlc=dlc)
                msg.timestamp = time.monotonic()
                self._rx.put(msg)
            self._reply(b"z\r" if kind == "t" else b"Z\r")
            return
        self.commands.append(line)
        if kind == "O" or kind == "L":
            self.is_open = True
        elif kind == "C":
            self.is_open = False
        if kind == "V":
            self._reply(b"V1013\r")
        elif kind == "N":
            self._reply(b"NSIM0\r")
        else:
            self._reply(b"\r")

    def _reply(self, data: bytes) -> None:
        with self._lock:
            try:
                os.write(self.master_fd, data)
            except (BlockingIOError, OSError):  # nobody reading (host gone): a real adapter drops too
                self.dropped_tx += 1

    def recv(self, timeout: float | None = None) -> can.Message | None:
        deadline = time.monotonic() + (timeout or 0.0)
        while True:
            try:
                return self._rx.get_nowait()
            except queue.Empty:
                pass
            left = deadline - time.monotonic()
            if left <= 0 or self._closed:
                return None
            self._pump(left)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self.is_open:
            return  # a closed adapter does not forward bus traffic to the host
        if msg.is_extended_id:
            line = f"T{msg.arbitration_id:08X}{msg.dlc:d}{bytes(msg.data).hex().upper()}\r"
        else:
            line = f"t{msg.arbitration_id:03X}{msg.dlc:d}{bytes(msg.data).hex().upper()}\r"
        self._reply(line.encode())

    def send_raw(self, data: bytes) -> None:
        """Raw bytes to the host (garbage tests)."""
        self._reply(data)

    def shutdown(self) -> None:
        self._closed = True
        close_fds(self.master_fd, self._slave_fd)
