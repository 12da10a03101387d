"""bench-offload's faults section: the server killed mid-run (time to halted:server_lost) and killed and restarted
(time to the robot's first answer again), with the tiny build on the static fixture."""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

from bench.offload import FIXTURE, REPO, SERVER_LOST_S, profile_cmd, robot_file
from tools.serve_process import ServeProcess, free_port


def _robot_proc(cmd: list[str]) -> tuple[subprocess.Popen, list[str], threading.Event]:
    """A robot process whose stdout is followed; the event is set once it has printed its third step."""
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    lines: list[str] = []
    third = threading.Event()

    def pump() -> None:
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("step   2"):
                third.set()
        third.set()

    threading.Thread(target=pump, daemon=True).start()
    return proc, lines, third


def _last_profile(runs: Path) -> dict:
    run = max(runs.iterdir(), key=lambda p: p.stat().st_mtime)
    return json.loads((run / "profile.json").read_text())


def bench_faults(work: Path) -> dict:
    """Kill the server after the robot's third step: time to halted:server_lost; then kill and restart it."""
    from tools.build_cache import cached_build

    build = cached_build("tiny", "fp32")
    out: dict[str, Any] = {"server_lost_s": SERVER_LOST_S}
    runs = work / "fault-runs"
    robot = robot_file(work, server_lost_s=SERVER_LOST_S)
    server = ServeProcess(build, free_port(), work / "mem-faults", "bench").wait_ready()
    proc, _, third = _robot_proc(profile_cmd(str(FIXTURE), 30, runs, robot, remote=server.endpoint))
    third.wait(600)
    killed_wall = time.time()
    server.proc.send_signal(signal.SIGKILL)
    server.stop()
    proc.wait(600)
    network = _last_profile(runs)["network"]
    out["server_lost_to_halt_ms"] = (network["halted_wall_s"] - killed_wall) * 1e3
    out["kill_to_lost_detected_ms"] = (network["lost_wall_s"] - killed_wall) * 1e3
    out["goal_server_lost_to_halt_ms"] = SERVER_LOST_S * 1e3 + 100

    robot = robot_file(work, server_lost_s=300.0)
    port = free_port()
    server = ServeProcess(build, port, work / "mem-faults", "bench").wait_ready()
    proc, _, third = _robot_proc(profile_cmd(str(FIXTURE), 5, runs, robot, remote=server.endpoint))
    third.wait(600)
    server.proc.send_signal(signal.SIGKILL)
    server.stop()
    server = ServeProcess(build, port, work / "mem-faults", "bench").wait_ready()
    proc.wait(600)
    server.stop()
    network = _last_profile(runs)["network"]
    out["reconnect_s"] = network["reconnects_s"][0]
    out["reconnect_after_ready_s"] = network["reconnected_wall_s"][0] - server.ready_wall_s
    print(f"faults: server lost -> halted {out['server_lost_to_halt_ms']:.0f} ms (bound {SERVER_LOST_S * 1e3:.0f} ms)"
          f", reconnect {out['reconnect_s']:.2f} s ({out['reconnect_after_ready_s']:.2f} s after the restarted "
          "server was ready)", flush=True)
    return out
