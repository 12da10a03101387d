"""Offload benchmark: the robot/workstation split over Zenoh on loopback against the same loop run locally.

For each build, the same dry-run `dynam3d profile` is run locally (`--build`) and remotely (`--remote`, against a
`dynam3d serve` process on 127.0.0.1) on the static fixture (320x240) and on a 640x480 sim recording made once at
the start (`dynam3d record --source sim`): both sides replay the same frames from an empty memory, so step i does the
same work on both, and neither pays the sim's render time. Each round is one local and one remote run; step i of the
remote run is paired with step i of the local one (`step_ms` of each recorded step, the warm-up left out), the order
alternates between rounds and the robot's and the server's cores swap every other pair of rounds, so drift and one
core's load cancel. `offload_overhead_ms_p50` = the median of the per-pair remote - local differences (goal <= 15 ms
at 640x480), with the 95 % order-statistic CI of that median and a verdict (met, missed, or not shown where the CI
straddles the goal: bench/offload_stats.py); the old p50 - p50 and the split's own spans (`offload_in_step_ms_*`)
stand beside it. Bytes each way per step come from the robot's `profile.json` (goal up <= 300 kB at 640x480, JPEG
90 + lossless depth). Where the machine has two cores or more, the robot's processes run on one half of them and
the server on the other (`os.sched_setaffinity`), so the overhead is the split's, not the two processes competing
for one core. Each process's CPU time per step (`robot_cpu_ms`, `server_cpu_ms`: p50/p95 in ms and as a share of one
core; all threads, from /proc when the robot prints each step) stands beside the wall-clock difference, the robot's
split by thread and stage in `robot_cpu_split_ms` (control thread: decide, gate, recorder; Zenoh's threads; the
reader thread with the frame encode); goal: robot CPU p50 <= 30 ms per step at 640x480. Then, with the tiny build
(bench/offload_faults.py): `server_lost_to_halt_ms` (the server killed; goal <= [remote] server_lost_s + 100 ms) and
`reconnect_s` (the server killed and started again at once: loss -> first answer, which includes the new server
loading its models, and `reconnect_after_ready_s`, its "serving" line -> the robot's first answer).

    python -m bench.offload [--builds tiny,demo] [--steps N] [--rounds R]   -> bench/results/offload.json
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import BenchRun
from bench.offload_stats import cpu_split, paired_overhead
from bench.proc_cpu import cores_of, cpu_ns, cpu_ns_by_thread_group, cpu_s, pin, split_cores
from tools.serve_process import ServeProcess, free_port

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "bench" / "results" / "offload.json"
CODE_PATHS = ("bench/offload.py", "bench/offload_stats.py", "bench/offload_faults.py", "bench/proc_cpu.py",
              "runtime/remote", "runtime/loop", "runtime/commands/serve.py", "runtime/frames/depth_units.py",
              "tools/serve_process.py")
FIXTURE = REPO / "tests" / "data" / "static"
REAL_D435_BAG = REPO / "tests" / "data" / "realsense" / "single_depth_color_640x480.bag"  # in the repository
SERVER_LOST_S = 1.0
SIM_FRAMES = 16  # enough for the longest profile run (steps + the warm-up step)
# per build and source: (timed steps per run, local/remote rounds); pairs = steps x rounds. The demo step is 1.6 s of
# models on one core, so its 640x480 source gets enough pairs for a CI of the median (~2.5 min), its 320x240 few
PLAN = {"tiny": {"static_320x240": (8, 3), "sim_640x480": (8, 4)},
        "demo": {"static_320x240": (3, 2), "sim_640x480": (6, 6)}}
GOAL_OVERHEAD_MS = 15.0


def robot_file(folder: Path, name: str = "bench", **remote: object) -> Path:
    path = folder / f"{name}.toml"
    lines = [f'name = "{name}"', "[camera]", "color_width = 640", "color_height = 480",
             "[extrinsic]", "xyz_m = [0.0, 0.0, 1.25]", "rpy_rad = [0.0, 0.25, 0.0]",  # the sim's pitched mount
             "[remote]"]
    path.write_text("\n".join(lines + [f"{k} = {json.dumps(v)}" for k, v in remote.items()]) + "\n")
    return path


def profile_cmd(source: str, steps: int, runs: Path, robot: Path, build: Path | None = None,
                remote: str | None = None) -> list[str]:
    where = ["--remote", remote] if remote else ["--build", str(build)]
    return [sys.executable, "-m", "runtime.cli", "profile", *where, "--robot", str(robot), "--source", source,
            "--steps", str(steps), "--dry-run", "--runs-dir", str(runs)]


OFFLOAD_STAGES = ("frame_encode", "net_send", "frame_decode", "server_other", "net_receive", "reply_decode")


def offload_ms(run: Path) -> list[float]:
    """Per step (warm-up left out), the time the split adds inside the step: encode, both network legs, the
    server's decode and bookkeeping, the robot's decode. Read from the step's own spans, so it is not blurred by
    the run-to-run noise of the networks' time on a shared machine."""
    per: dict[int, float] = {}
    for e in json.loads((run / "trace.json").read_text())["traceEvents"]:
        if e["name"] in OFFLOAD_STAGES:
            per[e["args"]["step"]] = per.get(e["args"]["step"], 0.0) + e["dur"] / 1e3
    return [v for k, v in sorted(per.items()) if k > 0]


STEP_LINE = re.compile(r"^step\s+(\d+)\s")
ROBOT_SPANS = ("frame_encode", "safety_gate", "record", "reply_decode")  # the robot's own CPU-bound stages


def one_run(cmd: list[str], runs: Path, server_pid: int | None = None,
            cores: set[int] | None = None) -> tuple[list[float], dict]:
    """Run one profile on `cores`; the step_ms of its recorded steps (warm-up left out) and its profile.json, with per
    step (warm-up left out) `offload_ms` for a remote run, the robot process's CPU time by thread group
    (`robot_cpu_ms`: bench.proc_cpu's groups, read from /proc when it prints each step's line) and, with
    `server_pid`, the server's over the same interval."""
    from runtime.sources.mcap_recording import McapRecording

    before = set(runs.iterdir()) if runs.exists() else set()
    robot_cpu: list[dict] = []
    server_cpu: list[float] = []
    allowed: dict[str, list[int]] = {}
    with tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=err, text=True,
                                preexec_fn=(lambda: os.sched_setaffinity(0, cores)) if cores else None)
        last: tuple[dict, float] | None = None
        for line in proc.stdout:
            if STEP_LINE.match(line):  # printed at each step's end: the CPU since the last line is this step's
                now = (cpu_ns_by_thread_group(proc.pid), cpu_ns(server_pid) if server_pid else 0.0)
                if last is None:
                    allowed["robot"] = cores_of(proc.pid)
                    allowed["server"] = cores_of(server_pid) if server_pid else []
                else:
                    robot_cpu.append({k: (v - last[0].get(k, 0.0)) / 1e6 for k, v in now[0].items()})
                    server_cpu.append((now[1] - last[1]) / 1e6)
                last = now
        code = proc.wait(1200)
        err.seek(0)
        if code != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{err.read()[-3000:]}")
    (run,) = set(runs.iterdir()) - before
    steps = [r["step_ms"] for _, _, r in McapRecording(run / "recording.mcap").iter_json("/dynam3d/step")]
    profile = json.loads((run / "profile.json").read_text())
    profile["offload_ms"] = offload_ms(run)
    profile["robot_cpu_ms"] = robot_cpu
    profile["server_cpu_ms"] = server_cpu if server_pid else []
    profile["robot_spans_ms"] = spans_ms(run, ROBOT_SPANS)
    profile["control_thread_cpu_ms"] = json.loads((run / "summary.json").read_text())["control_thread_cpu_ms"][1:]
    profile["cores_seen"] = allowed
    return steps[1:], profile


def spans_ms(run: Path, stages: tuple[str, ...]) -> dict[str, list[float]]:
    """Per stage of `stages`, its time per step (warm-up left out; 0 where a step had none), from trace.json."""
    per: dict[str, dict[int, float]] = {k: {} for k in stages}
    last = 0
    for e in json.loads((run / "trace.json").read_text())["traceEvents"]:
        step = e.get("args", {}).get("step")
        if step is None:
            continue
        last = max(last, step)
        if e["name"] in per:
            per[e["name"]][step] = per[e["name"]].get(step, 0.0) + e["dur"] / 1e3
    return {k: [v.get(i, 0.0) for i in range(1, last + 1)] for k, v in per.items()}


def _p(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def record_sim(work: Path) -> Path:
    """The 640x480 source: the sim's static scenario recorded once into an MCAP (frames and poses)."""
    out = work / "sim_640x480.mcap"
    cmd = [sys.executable, "-m", "runtime.cli", "record", "--source", "sim", "--scenario", "static",
           "--frames", str(SIM_FRAMES), "--width", "640", "--height", "480", "--out", str(out)]
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr[-3000:]}")
    return out


def round_setup(j: int, cores: tuple[set[int], set[int]] | None) -> tuple[tuple[str, str], set[int] | None,
                                                                           set[int] | None]:
    """Round `j`'s order (local first on even rounds, remote first on odd) and (robot cores, server cores): the two
    halves swapped every other pair of rounds, so four rounds see each order on each core once and neither drift
    nor one core's load lands on one side only."""
    order = ("local", "remote") if j % 2 == 0 else ("remote", "local")
    if cores is None:
        return order, None, None
    robot, server = cores if (j // 2) % 2 == 0 else (cores[1], cores[0])
    return order, robot, server


def bench_source(server: ServeProcess, build: Path, source: str, steps: int, rounds: int, work: Path,
                 ids: list[str]) -> dict:
    """`rounds` local/remote pairs of runs of `steps` timed steps each on `source`; the step of index i of a remote
    run is paired with the step of index i of its round's local run (same frames, same memory state)."""
    cores = split_cores()
    local_robot = robot_file(work, jpeg_quality=90)
    server_cpu_ms: list[float] = []
    local: list[float] = []
    remote: list[float] = []
    pairs: list[list[float]] = []  # per round
    networks: list[dict] = []
    direct: list[float] = []
    stages: dict[str, list[float]] = {}
    robot_cpu: list[dict] = []
    robot_cpu_local: list[dict] = []
    server_cpu: list[float] = []
    spans: dict[str, list[float]] = {}
    control: list[dict] = []
    cores_seen: list[dict] = []
    by_round: list[dict] = []  # every pair, for a look at drift, order and core effects
    for j in range(rounds):
        order, robot_cores, server_cores = round_setup(j, cores)
        pin(server.proc.pid, server_cores)  # every thread, those it started since included
        robot = robot_file(work, ids.pop(), jpeg_quality=90)  # a fresh robot id: an empty memory, as a local run
        got: dict[str, tuple[list[float], dict]] = {}
        for side in order:
            if side == "local":
                got[side] = one_run(profile_cmd(source, steps, work / "runs", local_robot, build=build),
                                    work / "runs", cores=robot_cores)
                continue
            cpu0 = cpu_s(server.proc.pid)
            got[side] = one_run(profile_cmd(source, steps, work / "runs", robot, remote=server.endpoint),
                                work / "runs", server.proc.pid, cores=robot_cores)
            server_cpu_ms.append(1e3 * (cpu_s(server.proc.pid) - cpu0) / max(1, len(got[side][0]) + 1))
        (ms_local, local_profile), (ms, profile) = got["local"], got["remote"]
        local += ms_local
        remote += ms
        diffs = [r - lo for lo, r in zip(ms_local, ms, strict=False)]
        pairs.append(diffs)
        by_round.append({"round": j, "first": order[0], "robot_cores": sorted(robot_cores or []),
                         "remote_minus_local_ms": [round(d, 2) for d in diffs],
                         "local_ms": [round(v, 1) for v in ms_local], "remote_ms": [round(v, 1) for v in ms]})
        robot_cpu_local += local_profile["robot_cpu_ms"]
        robot_cpu += profile["robot_cpu_ms"]
        cores_seen.append({"round": j, "first": order[0], **profile["cores_seen"]})
        server_cpu += profile["server_cpu_ms"]
        for k, v in profile["robot_spans_ms"].items():
            spans.setdefault(k, []).extend(v)
        control += profile["control_thread_cpu_ms"]
        networks.append(profile["network"])
        direct += profile["offload_ms"]
        for stage in set(local_profile["stages"]) | set(profile["stages"]):
            stages.setdefault(stage, [])
            stages[stage].append([p["stages"].get(stage, {}).get("p50_ms", 0.0) for p in (local_profile, profile)])
    net = networks[-1]
    paired = paired_overhead(pairs, GOAL_OVERHEAD_MS)
    paired["by_round"] = by_round
    return {
        "steps": len(local), "rounds": rounds, "step_ms_p50_local": _p(local, 50), "step_ms_p95_local": _p(local, 95),
        "step_ms_p50_remote": _p(remote, 50), "step_ms_p95_remote": _p(remote, 95),
        # the goal's figure: the median of the per-pair wall-clock differences, with its CI and what the CI says
        "offload_overhead_ms_p50": paired["median_ms"], "offload_overhead_paired": paired,
        "offload_overhead_ms_p50_unpaired": _p(remote, 50) - _p(local, 50),  # p50 remote - p50 local (old figure)
        # the split's own spans inside the remote step (encode, both legs, the server's decode, the reply's decode)
        "offload_in_step_ms_p50": _p(direct, 50), "offload_in_step_ms_p95": _p(direct, 95),
        "bytes_up_per_step": net["bytes_up"]["p50"], "bytes_down_per_step": net["bytes_down"]["p50"],
        "network_ms_p50": {k: net[k]["p50"] for k in ("send_ms", "server_ms", "receive_ms", "rtt_ms")},
        "network_ms_p95": {k: net[k]["p95"] for k in ("send_ms", "server_ms", "receive_ms", "rtt_ms")},
        "stage_ms_p50_local_remote": {k: np.mean(v, axis=0).round(2).tolist() for k, v in stages.items()},
        # the server's CPU time over each remote run (warm-up step included) per step: a mean, not a p50
        "server_cpu_ms_per_step_mean": float(np.mean(server_cpu_ms)),
        "server_cpu_share_of_one_core": float(np.mean(server_cpu_ms)) / max(1e-9, _p(remote, 50)),
        "cores": ({"halves": [sorted(cores[0]), sorted(cores[1])],
                   "rule": "robot on the first half, server on the second; swapped every other pair of rounds"}
                  if cores else "one core: not split"),
        "cores_seen_at_step_0": cores_seen,  # per round, the threads' affinity as the kernel had it, per process
        **cpu_split(robot_cpu, robot_cpu_local, server_cpu, control, encode_cpu_ms(source), _p(remote, 50)),
        "robot_spans_ms_p50": {k: _p(v, 50) for k, v in spans.items()},  # wall, for comparison
    }


def bench_build(preset: str, plan: dict[str, tuple[int, int]], work: Path, sources: dict[str, str]) -> dict:
    """Every source of `sources` on build `preset` against one server (started on the second half of the cores, so
    its sessions' thread pools are sized as a local run's on the first half): `plan[source]` = (steps, rounds)."""
    from tools.build_cache import cached_build

    build = cached_build(preset, "fp32")
    ids = [f"bench{i}" for i in range(sum(plan[name][1] for name in sources))]
    cores = split_cores()
    out: dict[str, Any] = {}
    with ServeProcess(build, free_port(), work / f"mem-{preset}", ",".join(ids),
                      cores=cores[1] if cores else None) as server:
        for name, source in sources.items():
            steps, rounds = plan[name]
            out[name] = r = bench_source(server, build, source, steps, rounds, work, ids)
            ci = r["offload_overhead_paired"]["ci95_ms"]
            print(f"{preset} {name}: step p50 local {r['step_ms_p50_local']:.0f} ms, remote "
                  f"{r['step_ms_p50_remote']:.0f} ms, overhead {r['offload_overhead_ms_p50']:.1f} ms (95% CI "
                  f"[{ci[0]:.1f}, {ci[1]:.1f}], {r['offload_overhead_paired']['pairs']} pairs; in-step "
                  f"{r['offload_in_step_ms_p50']:.1f} ms), robot CPU {r['robot_cpu_ms']['p50']:.1f} ms/step, up "
                  f"{r['bytes_up_per_step'] / 1e3:.0f} kB, down {r['bytes_down_per_step'] / 1e3:.1f} kB", flush=True)
    return out


def encode_cpu_ms(source: str, quality: int = 90, frames: int = 8) -> list[float]:
    """CPU time (this process, one thread) of the frame's JPEG + zstd depth for the first `frames` of `source`."""
    from runtime.remote.codec import frame_blobs
    from runtime.sources.open import open_recording

    out = []
    with open_recording(source) as recording:
        for _, frame in zip(range(frames), recording, strict=False):
            t0 = time.thread_time()
            frame_blobs(frame, quality)
            out.append((time.thread_time() - t0) * 1e3)
    return out


def bench_real_frame(repeats: int = 5) -> dict:
    """Bytes of a real D435 640x480 frame (the sim's rendered views compress far better) at JPEG 90 and 80."""
    from runtime.remote.codec import frame_blobs
    from runtime.sources.open import open_recording

    if not REAL_D435_BAG.exists():
        return {"skipped": f"{REAL_D435_BAG} not present"}
    with open_recording(str(REAL_D435_BAG)) as source:
        frame = source.read(5.0)
    out: dict[str, Any] = {"recording": REAL_D435_BAG.name, "valid_depth_fraction": frame.valid_depth_fraction}
    for quality in (90, 80):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            blobs = frame_blobs(frame, quality)
            times.append((time.perf_counter() - t0) * 1e3)
        out[f"jpeg{quality}"] = {"rgb_bytes": len(blobs["rgb"]), "depth_bytes": len(blobs["depth"]),
                                 "bytes_up_per_step": len(blobs["rgb"]) + len(blobs["depth"]),
                                 "encode_ms_p50": _p(times, 50), "encode_ms_p95": _p(times, 95)}
    print(f"real D435 640x480 frame: {out['jpeg90']['bytes_up_per_step'] / 1e3:.0f} kB up at JPEG 90 "
          f"(colour {out['jpeg90']['rgb_bytes'] / 1e3:.0f} kB, depth {out['jpeg90']['depth_bytes'] / 1e3:.0f} kB)",
          flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--builds", default="tiny,demo", help="comma-separated presets")
    parser.add_argument("--steps", type=int, default=None,
                        help="timed steps per profile run, after one warm-up (default: PLAN, per build and source)")
    parser.add_argument("--rounds", type=int, default=None,
                        help="local/remote rounds per build and source (default: PLAN; demo 640x480: 6 of 6 steps)")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    run = BenchRun.start()
    results: dict[str, Any] = {"transport": "zenoh peer-to-peer, tcp/127.0.0.1, shared memory off",
                               "goal_offload_overhead_ms_p50": GOAL_OVERHEAD_MS, "goal_bytes_up_per_step": 300_000,
                               "builds": {}}
    with tempfile.TemporaryDirectory(prefix="bench-offload-") as tmp:
        work = Path(tmp)
        sources = {"static_320x240": str(FIXTURE), "sim_640x480": str(record_sim(work))}
        results["sources"] = {"static_320x240": "tests/data/static (TUM folder)",
                              "sim_640x480": f"sim static scenario, {SIM_FRAMES} frames recorded to MCAP once per run"}
        for preset in [b.strip() for b in args.builds.split(",") if b.strip()]:
            plan = {name: (args.steps or steps, args.rounds or rounds)
                    for name, (steps, rounds) in PLAN.get(preset, {n: (6, 4) for n in sources}).items()}
            results["builds"][preset] = bench_build(preset, plan, work, sources)
        goals: dict[str, float] = {}
        for preset, per_source in results["builds"].items():
            key = f"offload_overhead_ms_p50_{preset}_640x480"
            results[key] = per_source["sim_640x480"]["offload_overhead_ms_p50"]
            goals[key] = GOAL_OVERHEAD_MS
            paired = per_source["sim_640x480"]["offload_overhead_paired"]
            results[f"offload_overhead_ms_p50_ci95_{preset}_640x480"] = paired["ci95_ms"]
            results[f"offload_overhead_verdict_{preset}_640x480"] = paired["verdict"]
            key = f"robot_cpu_ms_p50_{preset}_640x480"
            results[key] = per_source["sim_640x480"]["robot_cpu_ms"]["p50"]
            goals[key] = 30.0
        results["goals"] = goals
        results["goal_kinds"] = {k: "at_most" for k in goals}
        results["real_d435_640x480"] = bench_real_frame()
        from bench.offload_faults import bench_faults

        results["faults"] = bench_faults(work)
    run.write(args.out, results, CODE_PATHS)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
