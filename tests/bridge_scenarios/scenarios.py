"""Fault scenarios against the simulated firmwares, shared by the tests (which assert bounds) and `bench.bridge`
(which reports distributions): kill the host, lose feedback, e-stop mid-motion, garbage on the wire."""

from __future__ import annotations

import itertools
import json
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import can

from firmware_bridge.factory import open_base
from firmware_bridge.kobuki import protocol as kp
from firmware_bridge.sim.agilex import AgilexSimFirmware
from firmware_bridge.sim.kobuki import KobukiSimFirmware

_ids = itertools.count()
REPO = Path(__file__).resolve().parents[2]


def agilex_rig(limits: str = "test"):
    """(sim, started base) on a fresh virtual channel."""
    sim = AgilexSimFirmware(channel=f"scenario-{os.getpid()}-{next(_ids)}").start()
    return sim, open_base("agilex", channel=sim.channel, interface="virtual", limits=limits)


def kobuki_rig(limits: str = "test"):
    sim = KobukiSimFirmware().start()
    return sim, open_base("kobuki", channel=sim.port, limits=limits)


def rig(backend: str, limits: str = "test"):
    return agilex_rig(limits) if backend == "agilex" else kobuki_rig(limits)


def _wait_moving(sim, min_speed: float = 0.2, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v, w = sim.true_velocity()
        if abs(v) >= min_speed or abs(w) >= min_speed:
            return
        time.sleep(0.005)
    raise TimeoutError("the simulated base never started moving")


def _in_background(fn):
    pool = ThreadPoolExecutor(max_workers=1)
    holder: dict = {}

    def run():
        holder["result"] = fn()
        holder["t_end"] = time.monotonic()
        return holder

    return pool, pool.submit(run)


def stale_abort(backend: str = "agilex") -> dict:
    """Feedback stops mid-forward: seconds from the last feedback frame to the first zero command the base got."""
    sim, base = rig(backend)
    try:
        pool, fut = _in_background(lambda: base.forward(1.5))
        _wait_moving(sim)
        sim.pause_feedback(True)
        t_pause = time.monotonic()
        out = fut.result(timeout=5)
        pool.shutdown()
        time.sleep(0.15)
        if backend == "agilex":
            last_fb = sim.last_feedback_s
            zeros = [t for t, v, w in sim.commands if t > last_fb and v == 0.0 and w == 0.0]
            t_zero = zeros[0] if zeros else math.inf
        else:
            last_fb = t_pause  # the Kobuki sim's last frame went out within one period before the pause
            t_zero = out["t_end"]
        return {
            "result": out["result"],
            "abort_s": t_zero - last_fb,
            "true_velocity": sim.true_velocity(),
            "last_command": base.last_command,
        }
    finally:
        base.close()
        sim.stop()


def estop_abort(kind: str = "estop") -> dict:
    """E-stop (or RC override) pressed mid-forward on the AgileX sim: seconds until forward() returned."""
    sim, base = agilex_rig()
    try:
        pool, fut = _in_background(lambda: base.forward(1.5))
        _wait_moving(sim)
        t0 = time.monotonic()
        (sim.inject_estop if kind == "estop" else sim.inject_rc_override)(True)
        out = fut.result(timeout=5)
        pool.shutdown()
        refused = base.forward(0.1)
        return {"result": out["result"], "abort_s": out["t_end"] - t0, "refused": refused, "sim": sim, "base": base}
    except BaseException:
        base.close()
        sim.stop()
        raise


def garbage_motion(backend: str = "agilex", amount_m: float = 0.5) -> dict:
    """Forward while the base side spews garbage: wrong-DLC and unknown-id CAN frames, or random bytes and
    bad-checksum packets on serial. Returns the result, the true pose and the bridge's counters."""
    sim, base = rig(backend)
    stop = threading.Event()
    rng = random.Random(7)

    def spew() -> None:
        while not stop.is_set():
            if backend == "agilex":
                sim.send_raw(can.Message(arbitration_id=0x311, data=b"\x01\x02\x03", is_extended_id=False))
                sim.send_raw(can.Message(arbitration_id=0x211, data=b"", is_extended_id=False))
                sim.send_raw(can.Message(arbitration_id=rng.choice([0x123, 0x7FF, 0x251, 0x4A1]), data=b"\xff" * 8))
                sim.send_raw(can.Message(arbitration_id=0x20000080, is_error_frame=True))
            else:
                sim.send_raw(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40))))
                bad = bytearray(kp.packet(kp.BasicSensorData(0, 0, 0, 0, 9999, 9999, 0, 0, 0, 0, 0, 0).encode()))
                bad[-1] ^= 0x5A
                sim.send_raw(bytes(bad))
            time.sleep(0.007)

    t = threading.Thread(target=spew, daemon=True)
    try:
        t.start()
        result = base.forward(amount_m)
        turn = base.turn(math.radians(45))
        stop.set()
        t.join()
        x, y, yaw = sim.true_pose()
        h = base.status().link
        return {
            "result": result,
            "turn": turn,
            "forward_err_m": abs(x - amount_m),
            "turn_err_rad": abs(yaw - math.radians(45)),
            "bad_frames": h.bad_frames,
            "unknown_frames": h.unknown_frames,
            "frames_rx": h.frames_rx,
        }
    finally:
        stop.set()
        base.close()
        sim.stop()


def kill_host(distance_m: float = 1.5, python: str = sys.executable) -> dict:
    """The AgileX sim in its own process behind an SLCAN pty; the host (`python -m firmware_bridge.cli forward`) in
    another; SIGKILL the host mid-motion. Returns seconds from the kill to the sim's 500 ms timeout stopping it."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    sim = subprocess.Popen(
        [python, "-m", "firmware_bridge.sim.agilex"], cwd=REPO, env=env, text=True,
        stdin=subprocess.PIPE, stdout=subprocess.PIPE,
    )  # fmt: skip
    host = None
    try:
        channel = json.loads(sim.stdout.readline())["channel"]

        def query(cmd: str = "state") -> dict:
            sim.stdin.write(cmd + "\n")
            sim.stdin.flush()
            return json.loads(sim.stdout.readline())

        host = subprocess.Popen(
            [python, "-m", "firmware_bridge.cli", "forward", str(distance_m), "--backend", "agilex",
             "--interface", "slcan", "--channel", channel, "--limits", "test", "--full-speed"],
            cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        deadline = time.monotonic() + 20
        while True:
            state = query()
            if state["linear_mps"] >= 0.3:
                break
            if time.monotonic() > deadline or host.poll() is not None:
                raise RuntimeError(f"the host never got the simulated base moving: {state}")
            time.sleep(0.02)
        time.sleep(0.1)
        t_kill = time.monotonic()
        os.kill(host.pid, signal.SIGKILL)
        host.wait(timeout=5)
        time.sleep(0.9)
        after = query()
        stopped = after["stopped_by_timeout_s"]
        return {
            "kill_to_stop_s": (stopped - t_kill) if stopped is not None else math.inf,
            "last_command_to_stop_s": (stopped - after["last_command_s"]) if stopped is not None else math.inf,
            "linear_mps_after": after["linear_mps"],
            "x_m_at_kill": state["x_m"],
            "timeouts": after["timeouts"],
        }
    finally:
        if host is not None and host.poll() is None:
            host.kill()
        try:
            sim.stdin.write("quit\n")
            sim.stdin.flush()
            sim.wait(timeout=5)
        except Exception:
            sim.kill()
