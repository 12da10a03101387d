"""Loop benchmark: per-stage latency of whole steps over the static fixture, and the overhead around the networks.

`overhead_ms` of a step is everything that is not a network call or the segmenter: frame read, pre-processing,
memory bookkeeping (cull, insert, K-NN, zones), read-out, prompt and splice, decoding glue, the safety gate. It is
the step's wall time minus the time spent inside onnxruntime `run*` calls (timed by a proxy around every session)
minus the segmenter, with perception run sequentially so the parts add up. The fixture is read as `dynam3d run
--source` reads a recording: decoded, and its CLIP input and cell geometry made, ahead on an idle-priority thread,
as the camera's reader threads do live (`ReadAhead`, `BackgroundReader`; `preprocess` is then the time to find it
made; live, the cell geometry waits for the odometry pose and is made in the step). The
networks are the in-run baseline: the overhead is reported as a share of the step as well as in milliseconds.
Goal: `overhead_ms_p50` <= 10.

Each build runs in four variants, so what a real run adds is measured too: `plain` (no recorder; the untrained
policy mostly says "stop.", so the safety gate is idle), `recorder` (every frame and step record written to an MCAP
file as `dynam3d run` does), `gate_active` (each decided action is replaced by a 0.75 m forward motion after the
policy ran, so the obstacle gate checks the corridor every step) and `full`: the recorder, the active gate and the
collision monitor, as a robot runs them. A recording has no base, so `full` drives one: the AgileX sim firmware on a
private python-can virtual bus behind the real AgileX bridge (as `run --source sim` does, without the sim's
renderer, whose CPU would blur the figures), the motions closed-loop on its odometry, each watched by a real
`CollisionMonitor` that reads a camera looping over the fixture's frames at 30 fps (placed with the odometry, into
the gate's local map, as live) and may stop the base. The time the step waits for the base to drive (each monitored
motion, the reset after a monitor stop included) is subtracted like the networks' (`motion_ms_*`); what the monitor
costs is what remains on the control path (its threads' start and join, the local map it fed, the status record)
and its reader thread's CPU time per step (`monitor_cpu_ms_*`, off the control path, while the base drives).
Two more threads work off the control path, as on a robot: the gate's worker makes the decision frame's part of the
gate while the networks run (`gate_ahead_cpu_ms_*`, beside the control thread's `gate_cpu_ms_*`), and the recorder
writes the MCAP on its own thread (`recorder_thread_cpu_ms_per_step`, `recorder_dropped`).
Goals (`goals`, each the figure of the same key, at most): the `full` variant's overhead p95 <= 15 ms and
its `safety_gate` stage (the gate with its local map) p95 <= 3 ms, per build. Two more answer whether making the CLIP
input and the cell geometry ahead of the step (the "prepare ahead" chain) pays: `loaded` and `loaded_no_prepare` run
the plain loop while one busy process holds a core, with and without it; `prepare_p95_gain_ms` is the difference of
their step p95. p95 is reported beside every p50.

    python -m bench.loop [--builds tiny,demo] [--steps N] [--variants plain,recorder,gate_active,loaded,...]
                         [--viz-web-only]                                      -> bench/results/loop.json
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import BenchRun
from bench.loop_monitor import _monitored_base, _time_motions

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO / "tests" / "data" / "static"
OUT = REPO / "bench" / "results" / "loop.json"
# everything a step runs (the commands and cli excepted; the view for the viz_web row), and the exported graphs
CODE_PATHS = ("bench/loop.py", "bench/loop_monitor.py", "bench/loop_viz_web.py", "runtime/frames", "runtime/sources",
              "runtime/poses", "runtime/perception", "runtime/memory", "runtime/policy", "runtime/safety",
              "runtime/geometry", "runtime/artifacts", "runtime/loop/navigator.py", "runtime/loop/drive.py",
              "firmware_bridge", "runtime/loop/viz.py", "runtime/loop/viz_draw.py", "runtime/loop/viz_worker.py",
              "runtime/loop/viz_web.py", "runtime/profiling", "runtime/compat.py", "export", "models",
              "tests/data/static")


class TimedSession:
    """Wraps an InferenceSession; adds the wall time of each `run`/`run_with_*` call to a shared counter.

    With `calls`, each call's (start, end) `perf_counter` interval is appended too, so the overhead can be split by
    stage (`overhead_by_stage`). The timed methods are made once here, so the proxy adds as little as it can to the
    overhead it measures: an attribute lookup and two clock reads per call.
    """

    TIMED = ("run", "run_with_iobinding", "run_with_ort_values")

    def __init__(self, session: Any, counter: dict[str, float], calls: list[tuple[float, float]] | None = None) -> None:
        self._session = session
        for name in self.TIMED:
            if hasattr(session, name):
                setattr(self, name, self._timed(getattr(session, name), counter, calls))

    @staticmethod
    def _timed(method: Any, counter: dict[str, float], calls: list[tuple[float, float]] | None) -> Any:
        clock = time.perf_counter

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = clock()
            try:
                return method(*args, **kwargs)
            finally:
                t1 = clock()
                counter["network_s"] += t1 - t0
                if calls is not None:
                    calls.append((t0, t1))

        return timed

    def __getattr__(self, name: str) -> Any:
        return getattr(self._session, name)


VARIANTS = ("plain", "recorder", "gate_active", "full", "loaded", "loaded_no_prepare")
RECORDING = ("recorder", "full")
GATING = ("gate_active", "full")
MONITORED = ("full",)
LOADED = ("loaded", "loaded_no_prepare")


def _busy_process() -> Any:
    """One process spinning on a core for the loaded variants (the machine's other work, e.g. a ROS stack)."""
    import subprocess
    import sys

    return subprocess.Popen([sys.executable, "-c", "while True: pass"])
GATE_FORWARD_M = 0.75


class ForwardPolicy:
    """The policy, run in full, with each decided action replaced by a forward motion (gate-active variant)."""

    def __init__(self, policy: Any) -> None:
        self._policy = policy

    def step(self, inp: Any) -> Any:
        from dataclasses import replace

        from runtime.policy.actions import Action

        out = self._policy.step(inp)
        return replace(out, action=Action(stop=False, forward_m=GATE_FORWARD_M, move_steps=3, text=out.text))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._policy, name)


def bench_build(preset: str, steps: int, variant: str = "plain", workdir: Path | None = None,
                viz: Any = None, keep_steps: bool = False) -> dict:
    """Run `steps` dry-run steps (plus one warm-up) of the real loop over the static fixture in one variant.
    `keep_steps`: the result also holds each step's overhead (`overhead_ms_each`, the warm-up left out)."""
    import contextlib
    import tempfile

    from runtime.artifacts.manifest import load_build
    from runtime.artifacts.sessions import SessionFactory
    from runtime.compat import get_compat
    from runtime.config.robot import load_robot_config
    from runtime.frames.prepare import chain_prepares
    from runtime.loop.navigator import Navigator
    from runtime.memory.memory import Memory
    from runtime.memory.onnx_networks import OnnxMemoryNetworks
    from runtime.perception.stage import Perception
    from runtime.policy.policy import Policy, PolicyConfig
    from runtime.profiling import StageTimer
    from runtime.safety.gate import ObstacleGate
    from runtime.sources import open_recording
    from runtime.sources.read_ahead import ReadAhead
    from tools.build_cache import cached_build

    build = load_build(cached_build(preset))
    profile = get_compat(build.compat)
    sessions = SessionFactory(build)
    counter = {"network_s": 0.0, "motion_s": 0.0, "motions": 0, "monitor_cpu_s": 0.0}
    calls: list[tuple[float, float]] = []
    plain = sessions.session
    sessions.session = lambda name: TimedSession(plain(name), counter, calls)  # type: ignore[method-assign]
    memory = Memory(OnnxMemoryNetworks.from_build(build, sessions), profile)
    perception = Perception(sessions, profile, overlap=False)
    policy: Any = Policy(build, sessions, PolicyConfig(step_limit=10_000))
    if variant in GATING:
        policy = ForwardPolicy(policy)
    robot = load_robot_config("sim")
    timer = StageTimer()
    origin_s = time.perf_counter() - timer.now_s()
    per_step: list[dict] = []
    marks = {"t": time.perf_counter(), "net": 0.0, "motion": 0.0, "monitor": 0.0}

    def on_step(record: Any) -> None:
        now = time.perf_counter()
        per_step.append({"wall_ms": (now - marks["t"]) * 1e3,
                         "network_ms": (counter["network_s"] - marks["net"]) * 1e3,
                         "motion_ms": (counter["motion_s"] - marks["motion"]) * 1e3,
                         "monitor_cpu_ms": (counter["monitor_cpu_s"] - marks["monitor"]) * 1e3,
                         "stops": sum(1 for i in record.safety if i["kind"] in ("stop_zone", "camera_silent"))})
        marks["t"], marks["net"] = now, counter["network_s"]
        marks["motion"], marks["monitor"] = counter["motion_s"], counter["monitor_cpu_s"]

    # as `dynam3d run/profile --source` replays it: decoded, the CLIP input and cell geometry made ahead, at idle
    # priority
    prepare = None if variant == "loaded_no_prepare" else chain_prepares(perception.prepare, memory.prepare)
    with contextlib.ExitStack() as stack:
        if variant in LOADED:
            busy = _busy_process()
            stack.callback(busy.wait)
            stack.callback(busy.kill)
        source = stack.enter_context(ReadAhead(open_recording(FIXTURE), prepare=prepare))
        recorder = None
        if variant in RECORDING:
            from runtime.sources.mcap_background import BackgroundMcapWriter
            from runtime.sources.mcap_recording import McapWriter

            folder = Path(stack.enter_context(tempfile.TemporaryDirectory(dir=workdir)))
            recorder = BackgroundMcapWriter(McapWriter(folder / "recording.mcap",
                                                       T_base_cam=robot.extrinsic.T_base_cam()))
            stack.callback(recorder.close)
        gate = ObstacleGate(robot.extrinsic.T_base_cam(), step_m=0.25)
        base = monitor = pose_of = None
        if variant in MONITORED:
            base, monitor, pose_of = _monitored_base(stack, gate, counter)
        nav = Navigator(source, perception, memory, policy, gate, "go to the table", base=base, timer=timer,
                        dry_run=base is None, on_step=on_step, recorder=recorder, viz=viz, monitor=monitor,
                        pose_of=pose_of)
        _time_motions(nav.driver, counter)
        marks["t"] = time.perf_counter()
        result = nav.run(steps + 1, stop_on_action=False)
    per_stage = timer.per_step_ms()
    segment = per_stage.get("segment", np.zeros(len(per_step)))
    rows = per_step[1:]
    wall = np.array([r["wall_ms"] for r in rows])
    net = np.array([r["network_ms"] for r in rows])
    motion = np.array([r["motion_ms"] for r in rows])
    monitor_cpu = np.array([r["monitor_cpu_ms"] for r in rows])
    seg = np.asarray(segment[1 : len(per_step)])
    overhead = wall - net - seg - motion
    by_stage = overhead_by_stage(timer.spans, calls, origin_s, skip_steps=1, steps=len(rows))
    by_stage["between_stages"] = overhead - sum((v for k, v in by_stage.items() if k != "segment"), np.zeros(len(rows)))
    by_stage.pop("segment", None)
    if "motion" in by_stage:  # the motion stage's time outside the base's driving: the monitor's start and join
        by_stage["motion"] = by_stage["motion"] - motion
    moving = monitor_cpu[motion > 0]
    monitored = {
        "motions": int(counter["motions"]), "monitor_stops": int(sum(r["stops"] for r in rows)),
        "motion_ms_p50": float(np.percentile(motion, 50)), "motion_ms_p95": float(np.percentile(motion, 95)),
        "monitor_frames": monitor.frames_seen,
        "monitor_cpu_ms_p50": float(np.percentile(moving, 50)) if moving.size else 0.0,
        "monitor_cpu_ms_p95": float(np.percentile(moving, 95)) if moving.size else 0.0,
        "monitor_cpu_share_of_motion_p50": float(np.percentile(moving / motion[motion > 0], 50)) if moving.size
        else 0.0,
    } if monitor is not None else {}
    return {
        "variant": variant,
        "steps": len(rows),
        "ended_by": result.ended_by,
        "gate_checks": int(sum(1 for st in result.steps[1:] if not st.is_stop)) if variant in GATING else 0,
        "stages": timer.summary(skip_steps=1),
        "step_ms_p50": float(np.percentile(wall, 50)),
        "step_ms_p95": float(np.percentile(wall, 95)),
        "network_ms_p50": float(np.percentile(net, 50)),
        "network_ms_p95": float(np.percentile(net, 95)),
        "segmenter_ms_p50": float(np.percentile(seg, 50)),
        "segmenter_ms_p95": float(np.percentile(seg, 95)),
        "overhead_ms_p50": float(np.percentile(overhead, 50)),
        "overhead_ms_p95": float(np.percentile(overhead, 95)),
        "overhead_share_p50": float(np.percentile(overhead / wall, 50)),
        "overhead_by_stage_ms_p50": {k: float(np.percentile(v, 50)) for k, v in by_stage.items()},
        "overhead_by_stage_ms_p95": {k: float(np.percentile(v, 95)) for k, v in by_stage.items()},
        "prompt_tokens_p50": float(np.percentile([s.policy["prompt_tokens"] for s in result.steps[1:]], 50)),
        **monitored,
        # the control thread's CPU time in the gate (its plan), per step that gated: a figure load cannot inflate
        "gate_cpu_ms_p50": _pct([c["gate"] for c in nav.cpu_ms[1:] if "gate" in c], 50),
        "gate_cpu_ms_p95": _pct([c["gate"] for c in nav.cpu_ms[1:] if "gate" in c], 95),
        "record_cpu_ms_p50": _pct([c["record"] for c in nav.cpu_ms[1:] if "record" in c], 50),
        "record_cpu_ms_p95": _pct([c["record"] for c in nav.cpu_ms[1:] if "record" in c], 95),
        # off the control thread: the gate's worker on each gated frame, the recorder's writer thread per step
        "gate_ahead_cpu_ms_p50": _pct([c["gate_ahead"] for c in nav.cpu_ms[1:] if "gate_ahead" in c], 50),
        "gate_ahead_cpu_ms_p95": _pct([c["gate_ahead"] for c in nav.cpu_ms[1:] if "gate_ahead" in c], 95),
        **({"recorder_thread_cpu_ms_per_step": recorder.write_cpu_s * 1e3 / (steps + 1),
            "recorder_dropped": sum(recorder.dropped.values())} if recorder is not None else {}),
        **({"overhead_ms_each": overhead.tolist()} if keep_steps else {}),
    }


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else 0.0


def overhead_by_stage(spans: list[Any], calls: list[tuple[float, float]], origin_s: float, skip_steps: int,
                      steps: int) -> dict[str, np.ndarray]:
    """Per stage and step, the span's time outside network calls (ms): where the overhead is spent.

    `calls` are `perf_counter` intervals; spans start at `origin_s` + `start_s`. A stage run twice in a step is
    summed. Time between the stages (the loop's own glue) is what remains of the step's overhead.
    """
    starts = np.array([c[0] for c in calls]) - origin_s
    ends = np.array([c[1] for c in calls]) - origin_s
    out: dict[str, np.ndarray] = {}
    for span in spans:
        row = span.step - skip_steps
        if not 0 <= row < steps:
            continue
        lo, hi = span.start_s, span.start_s + span.duration_s
        inside = np.clip(np.minimum(ends, hi) - np.maximum(starts, lo), 0.0, None).sum() if calls else 0.0
        out.setdefault(span.stage, np.zeros(steps))[row] += (span.duration_s - inside) * 1e3
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--builds", default="tiny,demo", help="comma-separated presets to benchmark")
    parser.add_argument("--steps", type=int, default=20, help="timed steps per build and variant (after a warm-up)")
    parser.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated, of " + ", ".join(VARIANTS))
    parser.add_argument("--no-viz-web", dest="viz_web", action="store_false",
                        help="skip the --viz web row (it needs the [viz] extra)")
    parser.add_argument("--viz-web-only", action="store_true",
                        help="run only the --viz web row (with its own plain baseline), no other variant")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    if args.viz_web_only and not args.viz_web:
        parser.error("--viz-web-only and --no-viz-web exclude each other; drop one")
    variants = [] if args.viz_web_only else [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        parser.error(f"--variants: unknown {', '.join(unknown)}; choose from {', '.join(VARIANTS)}")
    run = BenchRun.start()
    results: dict[str, Any] = {"fixture": str(FIXTURE.relative_to(REPO)), "goal_overhead_ms_p50": 10.0, "builds": {}}
    for preset in [b.strip() for b in args.builds.split(",") if b.strip()]:
        per_variant = results["builds"].setdefault(preset, {})
        for variant in variants:
            t0 = time.perf_counter()
            r = per_variant[variant] = bench_build(preset, args.steps, variant)
            print(f"{preset}/{variant}: step p50 {r['step_ms_p50']:.0f} (p95 {r['step_ms_p95']:.0f}) ms, networks "
                  f"{r['network_ms_p50']:.0f} ms, segmenter {r['segmenter_ms_p50']:.1f} ms, overhead p50 "
                  f"{r['overhead_ms_p50']:.1f} (p95 {r['overhead_ms_p95']:.1f}) ms ({r['overhead_share_p50']:.1%}) "
                  f"[{time.perf_counter() - t0:.0f} s]", flush=True)
            if r["gate_cpu_ms_p50"]:
                print(f"  gate CPU p50 {r['gate_cpu_ms_p50']:.2f} (p95 {r['gate_cpu_ms_p95']:.2f}) ms (its worker "
                      f"ahead p50 {r['gate_ahead_cpu_ms_p50']:.2f}), recorder CPU p50 {r['record_cpu_ms_p50']:.2f} "
                      f"(p95 {r['record_cpu_ms_p95']:.2f}) ms (its thread "
                      f"{r.get('recorder_thread_cpu_ms_per_step', 0.0):.2f} per step, {r.get('recorder_dropped', 0)} "
                      "dropped)", flush=True)
            if "motions" in r:
                print(f"  monitored motions {r['motions']} ({r['monitor_stops']} monitor stops), motion p50 "
                      f"{r['motion_ms_p50']:.0f} ms, monitor thread CPU p50 {r['monitor_cpu_ms_p50']:.1f} (p95 "
                      f"{r['monitor_cpu_ms_p95']:.1f}) ms per step, {r['monitor_frames']} frames", flush=True)
            parts = sorted(r["overhead_by_stage_ms_p50"].items(), key=lambda kv: -kv[1])
            print("  overhead by stage, p50 ms: " + ", ".join(f"{k} {v:.2f}" for k, v in parts if v >= 0.05),
                  flush=True)
        if args.viz_web:
            from bench.loop_viz_web import bench_viz_web

            r = per_variant["viz_web"] = bench_viz_web(preset, args.steps)
            print(f"{preset}/viz_web: overhead p95 {r['overhead_ms_p95']:.1f} ms vs {r['plain_overhead_ms_p95']:.1f} "
                  f"without (delta {r['viz_overhead_p95_delta_ms']:+.1f}, goal <= 3), log_step p50 "
                  f"{r['log_step_ms_p50']:.2f} (p95 {r['log_step_ms_p95']:.2f}) ms, drew {r['viz']['logged']} of "
                  f"{r['viz']['submitted']} steps (at most {r['viz_max_hz']:g} Hz); CPU ms per step beside the loop: "
                  + ", ".join(f"{k} {v:.1f}" for k, v in r["beside_cpu_ms_per_step"].items()),
                  flush=True)
        if all(v in per_variant for v in LOADED):
            with_p, without = per_variant["loaded"], per_variant["loaded_no_prepare"]
            per_variant["prepare_p95_gain_ms"] = without["step_ms_p95"] - with_p["step_ms_p95"]
            per_variant["prepare_p50_gain_ms"] = without["step_ms_p50"] - with_p["step_ms_p50"]
            print(f"{preset}: prepare ahead under load saves {per_variant['prepare_p50_gain_ms']:.1f} ms p50, "
                  f"{per_variant['prepare_p95_gain_ms']:.1f} ms p95", flush=True)
    goals: dict[str, float] = {}
    for preset, per_variant in results["builds"].items():
        full = per_variant.get("full")
        if full is None:
            continue
        results[f"overhead_ms_p95_{preset}_full"] = full["overhead_ms_p95"]
        goals[f"overhead_ms_p95_{preset}_full"] = 15.0
        results[f"gate_ms_p95_{preset}_full"] = full["overhead_by_stage_ms_p95"].get("safety_gate", 0.0)
        goals[f"gate_ms_p95_{preset}_full"] = 3.0
    results["goals"] = goals
    results["goal_kinds"] = {k: "at_most" for k in goals}
    path = run.write(args.out, results, CODE_PATHS)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
