"""Bridge benchmark: deadman (host killed -> base stopped), stale-feedback and e-stop abort latencies, motion error
against the simulated firmwares' true pose, and garbage frames survived. Writes bench/results/bridge.json.

The baseline measured in the same run is the base firmware's own 500 ms command timeout, measured from the last
command the base received; `deadman_stop_ms` is measured from the host kill, so it can only be close to that."""

from __future__ import annotations

import json
import math
import statistics
import time
from pathlib import Path

import numpy as np

from bench.common import BenchRun
from firmware_bridge.sim import scenarios

RESULTS = Path(__file__).resolve().parent / "results" / "bridge.json"
CODE_PATHS = ("bench/bridge.py", "firmware_bridge")


def _summary(values: list[float]) -> dict:
    return {
        "p50": statistics.median(values),
        "p95": float(np.percentile(values, 95)),
        "max": max(values),
        "min": min(values),
        "n": len(values),
        "values": [round(v, 2) for v in values],
    }


def main(runs: int = 10) -> dict:
    """Run every scenario `runs` times (the smaller ones half as often) and write bench/results/bridge.json."""
    run = BenchRun.start()
    t0 = time.monotonic()
    kills = [scenarios.kill_host() for _ in range(runs)]
    n_small = max(3, runs // 2)
    stale = {b: [scenarios.stale_abort(b)["abort_s"] * 1000 for _ in range(n_small)] for b in ("agilex", "kobuki")}
    estop = []
    for _ in range(n_small):
        out = scenarios.estop_abort("estop")
        estop.append(out["abort_s"] * 1000)
        out["base"].close()
        out["sim"].stop()
    fwd, turn, bad = {}, {}, {}
    for backend in ("agilex", "kobuki"):
        sim, base = scenarios.rig(backend)
        try:
            f, t = [], []
            for _ in range(3):
                x0 = sim.true_pose()[0]
                base.forward(0.5)
                f.append(abs(sim.true_pose()[0] - x0 - 0.5) * 1000)
                for sign in (1, -1):
                    y0 = sim.true_pose()[2]
                    base.turn(sign * math.radians(45))
                    t.append(math.degrees(abs(sim.true_pose()[2] - y0 - sign * math.radians(45))))
                x0 = sim.true_pose()[0]
                base.forward(-0.5)
            fwd[backend], turn[backend] = _summary(f), _summary(t)
        finally:
            base.close()
            sim.stop()
        g = scenarios.garbage_motion(backend)
        bad[backend] = {
            "bad_frames": g["bad_frames"],
            "unknown_frames": g["unknown_frames"],
            "motion_ok": g["result"].ok and g["turn"].ok,
            "forward_err_mm": g["forward_err_m"] * 1000,
        }
    results = {
        "deadman_stop_ms": _summary([k["kill_to_stop_s"] * 1000 for k in kills]),
        "baseline_base_timeout_ms": _summary([k["last_command_to_stop_s"] * 1000 for k in kills]),
        "stale_abort_ms": {b: _summary(v) for b, v in stale.items()},
        "estop_abort_ms": _summary(estop),
        "forward_err_mm": fwd,
        "turn_err_deg": turn,
        "bad_frames_survived": bad,
        "bounds": {"deadman_stop_ms": 600, "stale_abort_ms": 300},
        "wall_s": time.monotonic() - t0,
    }
    run.write(RESULTS, results, CODE_PATHS)
    return results


if __name__ == "__main__":
    r = main()
    print(json.dumps({k: (v.get("p50"), v.get("max")) if isinstance(v, dict) and "p50" in v else v
                      for k, v in r.items() if k != "provenance"}, indent=1, default=str))  # fmt: skip
