"""Bridge benchmark -> bench/results/bridge.json: which layer stops the base when the host dies, freezes or faults,
how fast, and how well turns close on a base that is not ideal.

Figures (goal in `bounds`):
- `kill_host_stop_ms`: host process SIGKILLed mid-motion -> the base stopped; `kill_stopped_by` names the layer that
  did it (the AgileX firmware's own 500 ms command timeout: the host is dead). Baseline in the same run: that
  timeout measured from the last command the base received (`baseline_base_timeout_ms`).
- `freeze_resume_moved`: host SIGSTOPped 1 s mid-motion and continued, 20 times: freezes after which the base drove
  again before reset() (goal 0). Separate processes over an SLCAN pty.
- `tick_exception_zero_ms`: an exception injected into a control tick -> the first zero on the wire, per backend.
- `turn_err_deg`: 90 degree turns on a base with 15 % slip and a true track 20 % off the host's, per heading source;
  `wheels` (differencing, the old way) is the baseline.
- `false_link_faults`: link faults over 200 SLCAN motions with two busy threads beside the host; baseline: false
  pyserial write timeouts of the old write path under the same load.
- stale-feedback and e-stop abort latencies, ideal-base motion errors, garbage survived (as before).
"""

from __future__ import annotations

import json
import math
import statistics
import time
from pathlib import Path

from bench.common import BenchRun
from tests.bridge_scenarios import guard_scenarios, scenarios
from tests.bridge_scenarios.freeze_scenarios import freeze_resume
from tests.bridge_scenarios.heading_scenarios import turn_error
from tests.bridge_scenarios.load_scenarios import motions_under_load

RESULTS = Path(__file__).resolve().parent / "results" / "bridge.json"
CODE_PATHS = ("bench/bridge.py", "firmware_bridge", "tests/bridge_scenarios")
REPO = Path(__file__).resolve().parents[1]


def _summary(values: list[float]) -> dict:
    ordered = sorted(values)
    p95 = ordered[min(len(ordered) - 1, math.ceil(0.95 * len(ordered)) - 1)]
    return {"p50": statistics.median(values), "p95": p95, "max": max(values), "min": min(values), "n": len(values),
            "values": [round(v, 2) for v in values]}  # fmt: skip


def _kill_layer(k: dict) -> str:
    if k["timeouts"] >= 1 and k["last_command_to_stop_s"] >= 0.45:
        return "agilex firmware 500 ms command timeout"
    return "unexpected: not the firmware timeout"


def _ideal_motions() -> tuple[dict, dict]:
    fwd, turn = {}, {}
    for backend in ("agilex", "kobuki"):
        sim, base = scenarios.rig(backend)
        try:
            f, t = [], []
            for _ in range(1):
                x0 = sim.true_pose()[0]
                base.forward(0.5)
                f.append(abs(sim.true_pose()[0] - x0 - 0.5) * 1000)
                for sign in (1, -1):
                    y0 = sim.true_pose()[2]
                    base.turn(sign * math.radians(45))
                    t.append(math.degrees(abs(sim.true_pose()[2] - y0 - sign * math.radians(45))))
                base.forward(-0.5)
            fwd[backend], turn[backend] = _summary(f), _summary(t)
        finally:
            base.close()
            sim.stop()
    return fwd, turn


def main(kills: int = 3, freezes: int = 20, load_motions: int = 200, turns: int = 5) -> dict:
    run = BenchRun.start()
    t0 = time.monotonic()
    kill = [scenarios.kill_host() for _ in range(kills)]
    frozen = freeze_resume(freezes=freezes, freeze_s=1.0)
    tick = {b: [guard_scenarios.tick_exception(b) for _ in range(3)] for b in ("agilex", "kobuki")}
    turn_err = {s: [turn_error(s, 90.0, 0.2, 0.15, seed=i)["err_deg"] for i in range(turns)]
                for s in ("base_rate", "gyro", "wheels")}  # fmt: skip
    load = motions_under_load(motions=load_motions, busy_threads=2, amount_m=0.01)
    stale = {b: [scenarios.stale_abort(b)["abort_s"] * 1000 for _ in range(2)] for b in ("agilex", "kobuki")}
    estop = []
    for _ in range(2):
        out = scenarios.estop_abort("estop")
        estop.append(out["abort_s"] * 1000)
        out["base"].close()
        out["sim"].stop()
    fwd, turn_ideal = _ideal_motions()
    garbage = {b: scenarios.garbage_motion(b) for b in ("agilex", "kobuki")}
    results = {
        "kill_host_stop_ms": _summary([k["kill_to_stop_s"] * 1000 for k in kill]),
        "kill_stopped_by": sorted({_kill_layer(k) for k in kill}),
        "baseline_base_timeout_ms": _summary([k["last_command_to_stop_s"] * 1000 for k in kill]),
        "freeze_resume_moved": frozen["moved"],
        "freeze": {"freezes": freezes, "freeze_s": 1.0, "reasons": sorted({r["reason"] for r in frozen["records"]}),
                   "stopped_during_freeze_by": "agilex firmware 500 ms command timeout"
                   if all(r["stopped_by_base_timeout"] for r in frozen["records"]) else "mixed",
                   "reset_ok": sum(r["reset_ok"] for r in frozen["records"])},  # fmt: skip
        "tick_exception_zero_ms": {b: _summary([o["zero_ms"] for o in v]) for b, v in tick.items()},
        "tick_exception_reason": sorted({o["result"].reason for v in tick.values() for o in v}),
        "turn_err_deg": {
            "setup": "90 deg turns, slip 0.15, true track 1.2 x the host's, rate noise 0.01 rad/s, jitter 4 ms",
            **{s: _summary(v) for s, v in turn_err.items()},
            "max": max(turn_err["base_rate"]),
            "baseline": "wheels",
        },
        "false_link_faults": load["false_link_faults"],
        "load": {k: load[k] for k in ("motions", "busy_threads", "reasons", "frames_tx", "baseline_writes",
                                      "baseline_pyserial_timeouts")},  # fmt: skip
        "stale_abort_ms": {b: _summary(v) for b, v in stale.items()},
        "estop_abort_ms": _summary(estop),
        "forward_err_mm": fwd,
        "turn_err_deg_ideal_base": turn_ideal,
        "bad_frames_survived": {b: {"bad_frames": g["bad_frames"], "unknown_frames": g["unknown_frames"],
                                    "motion_ok": g["result"].ok and g["turn"].ok,
                                    "forward_err_mm": g["forward_err_m"] * 1000} for b, g in garbage.items()},
        "bounds": {"kill_host_stop_ms": 600, "stale_abort_ms": 300, "turn_err_deg": 1.0, "freeze_resume_moved": 0,
                   "tick_exception_zero_ms": 100, "false_link_faults": 0},  # fmt: skip
        "wall_s": time.monotonic() - t0,
    }
    run.write(RESULTS, results, CODE_PATHS)
    return results


if __name__ == "__main__":
    r = main()
    keys = ("kill_host_stop_ms", "kill_stopped_by", "freeze_resume_moved", "tick_exception_zero_ms", "turn_err_deg",
            "false_link_faults", "load", "wall_s")  # fmt: skip
    print(json.dumps({k: r[k] for k in keys}, indent=1, default=str)[:4000])
