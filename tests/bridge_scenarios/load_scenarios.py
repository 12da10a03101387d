"""SLCAN under load: the AgileX simulated firmware in its own process behind an SLCAN pty, the host in this process
with busy Python threads beside it (they hold the GIL most of the time). Counts link faults over many motions, and
measures the old write path (pyserial `write` with a 10 ms timeout) under the same load as the baseline."""

from __future__ import annotations

import os
import threading
import time

import serial

from firmware_bridge.errors import ResetRefused
from firmware_bridge.factory import open_base
from tests.bridge_scenarios.freeze_scenarios import JsonProcess


def _busy(stop: threading.Event) -> None:
    x = 0
    while not stop.is_set():
        for i in range(10_000):
            x += i * i


def motions_under_load(motions: int = 20, busy_threads: int = 2, amount_m: float = 0.03) -> dict:
    """Alternate forward(+amount) and forward(-amount) `motions` times. A link fault is a motion ending `link_down`
    or any send error; the baseline counts pyserial write timeouts of the same frame on a second pty under load."""
    sim = JsonProcess(["firmware_bridge.sim.agilex"])
    stop = threading.Event()
    workers = [threading.Thread(target=_busy, args=(stop,), daemon=True) for _ in range(busy_threads)]
    reasons: dict[str, int] = {}
    try:
        channel = sim.read()["channel"]
        with open_base("agilex", channel=channel, interface="slcan", limits="test") as base:
            for w in workers:
                w.start()
            for i in range(motions):
                r = base.forward(amount_m if i % 2 == 0 else -amount_m)
                reasons[r.reason] = reasons.get(r.reason, 0) + 1
                if base.status().latched is not None:
                    _reset(base)
            health = base.status().link
            baseline = _pyserial_timeouts(writes=motions * 20)
        return {
            "motions": motions,
            "busy_threads": busy_threads,
            "false_link_faults": reasons.get("link_down", 0) + health.send_errors,
            "reasons": reasons,
            "frames_tx": health.frames_tx,
            "baseline_pyserial_timeouts": baseline["timeouts"],
            "baseline_writes": baseline["writes"],
        }
    finally:
        stop.set()
        sim.send("quit")
        sim.close()


def _reset(base, tries: int = 10) -> None:
    """reset(), retried: under this load the feedback can be momentarily older than the staleness bound."""
    for i in range(tries):
        try:
            base.reset()
            return
        except ResetRefused:
            if i == tries - 1:
                raise
            time.sleep(0.1)


def _pyserial_timeouts(writes: int) -> dict:
    """The write path the bridge used before: pyserial write(timeout=0.01) of one SLCAN line on a pty whose other end
    drains everything, under the load running now. Every timeout counted here is false (all bytes went out)."""
    master, slave = os.openpty()
    port = serial.Serial(os.ttyname(slave), 115200, timeout=0, write_timeout=0.01)
    drain = threading.Event()

    def reader() -> None:
        while not drain.is_set():
            try:
                os.read(master, 4096)
            except OSError:
                return

    threading.Thread(target=reader, daemon=True).start()
    timeouts = 0
    try:
        for _ in range(writes):
            try:
                port.write(b"t1118000000000000000000\r")
            except serial.SerialTimeoutException:
                timeouts += 1
            time.sleep(0.002)
    finally:
        drain.set()
        port.close()
        os.close(slave)
        os.close(master)
    return {"writes": writes, "timeouts": timeouts}
