"""Freeze the host: the AgileX simulated firmware in its own process behind an SLCAN pty, the host
(`tests.bridge_scenarios.freeze_host`) in another; SIGSTOP the host mid-motion for `freeze_s`, SIGCONT it, and watch
whether the base drives again before `reset()`. Shared by tests (which assert) and `bench.bridge` (which counts)."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


class JsonProcess:
    """A child speaking one JSON line per request on stdin/stdout; a reader thread makes reads bounded."""

    def __init__(self, args: list[str], python: str = sys.executable) -> None:
        env = dict(os.environ, PYTHONPATH=str(REPO))
        self.proc = subprocess.Popen([python, "-m", *args], cwd=REPO, env=env, text=True, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)  # fmt: skip
        self._lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._lines.put(line)

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def read(self, timeout_s: float = 10.0) -> dict:
        try:
            return json.loads(self._lines.get(timeout=timeout_s))
        except queue.Empty:
            raise TimeoutError(f"no reply from {self.proc.args} within {timeout_s} s") from None

    def ask(self, line: str, timeout_s: float = 10.0) -> dict:
        self.send(line)
        return self.read(timeout_s)

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                os.kill(self.proc.pid, signal.SIGCONT)
                self.send("quit")
                self.proc.wait(timeout=5)
            except Exception:
                self.proc.kill()
                self.proc.wait(timeout=5)


def freeze_resume(freezes: int = 3, freeze_s: float = 1.0, distance_m: float = 1.5) -> dict:
    """Repeat: forward, SIGSTOP the host once the base moves, wait, SIGCONT. A freeze counts as `moved` when the
    base received a non-zero command after SIGCONT or its true pose changed after it. Returns counts and results."""
    sim = JsonProcess(["firmware_bridge.sim.agilex"])
    host = None
    try:
        channel = sim.read()["channel"]
        host = JsonProcess(["tests.bridge_scenarios.freeze_host", "--channel", channel, "--interface", "slcan"])
        host.read(timeout_s=20)
        records = []
        for _ in range(freezes):
            host.send(f"forward {distance_m}")
            deadline = time.monotonic() + 10
            while sim.ask("state")["linear_mps"] < 0.2:
                if time.monotonic() > deadline:
                    raise RuntimeError("the host never got the simulated base moving")
                time.sleep(0.01)
            os.kill(host.proc.pid, signal.SIGSTOP)
            time.sleep(freeze_s)
            before = sim.ask("state")
            t_cont = time.monotonic()
            os.kill(host.proc.pid, signal.SIGCONT)
            result = host.read()
            time.sleep(0.3)
            after = sim.ask("state")
            moved_m = abs(after["x_m"] - before["x_m"]) + abs(after["yaw_rad"] - before["yaw_rad"])
            resent = after["last_nonzero_command_s"] > t_cont
            reset = host.ask("reset")
            records.append({"reason": result.get("reason"), "detail": result.get("detail", ""),
                            "moved": resent or moved_m > 1e-4, "moved_m": moved_m, "resent_nonzero": resent,
                            "stopped_by_base_timeout": before["linear_mps"] == 0.0, "reset_ok": "reset" in reset})
        return {"freezes": freezes, "moved": sum(r["moved"] for r in records), "records": records}
    finally:
        if host is not None:
            host.close()
        sim.send("quit")
        sim.close()


def sim_freeze(freeze_s: float = 0.6, distance_m: float = 1.5) -> dict:
    """The other side freezes: SIGSTOP the simulated firmware's process mid-motion (host in this process over SLCAN),
    SIGCONT it. The host must latch `feedback_stale`; the base must not move after it continues."""
    from firmware_bridge.factory import open_base
    from tests.bridge_scenarios.scenarios import _in_background

    sim = JsonProcess(["firmware_bridge.sim.agilex"])
    try:
        channel = sim.read()["channel"]
        with open_base("agilex", channel=channel, interface="slcan", limits="test") as base:
            pool, fut = _in_background(lambda: base.forward(distance_m))
            deadline = time.monotonic() + 10
            while sim.ask("state")["linear_mps"] < 0.2:
                if time.monotonic() > deadline:
                    raise RuntimeError("the host never got the simulated base moving")
                time.sleep(0.01)
            os.kill(sim.proc.pid, signal.SIGSTOP)
            time.sleep(freeze_s)
            os.kill(sim.proc.pid, signal.SIGCONT)
            result = fut.result(timeout=10)["result"]
            pool.shutdown()
            time.sleep(0.2)
            first = sim.ask("state")
            time.sleep(0.4)
            second = sim.ask("state")
            return {"result": result, "moved_after_m": abs(second["x_m"] - first["x_m"]),
                    "linear_mps": second["linear_mps"], "latched": base.status().latched}  # fmt: skip
    finally:
        os.kill(sim.proc.pid, signal.SIGCONT)
        sim.send("quit")
        sim.close()
