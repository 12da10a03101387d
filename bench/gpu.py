"""Device check: the paper preset (random weights, real widths) on one execution provider, as one command.

For each `--quants` build (default fp16 and int4, exported for `--providers`, with `--layers` decoder layers, 32 =
full depth) it times, on the provider it asks for and nowhere else (a session ORT put on another provider is an
error, never a silent fallback): the decoder's prefill at `--prefill-tokens` (800), per-token decode at that context
with the device-resident `OrtDecoder` and, as the in-run baseline, the previous `ValuesDecoder` (cache through host
values), the memory CLIP and the VLM tower on one view, and whole dry-run steps of the real loop over the static
fixture (memory update with the networks, CLIP, tokens, decoding; `make bench-loop`'s loop). Goals on an H100 /
RTX 4090-class GPU: full step <= 300 ms p50, decode <= 15 ms per token for the int4 3.8B decoder.

    make bench-gpu                                   # a GPU machine: cuda, 32 layers -> bench/results/gpu.json
    python -m bench.gpu --providers cpu --layers 2   # the same script on the CPU -> bench/results/gpu-cpu-check.json

Results measured on anything but a GPU provider are never written as gpu.json.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import BenchRun, cpu_snapshot, others_share

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
FIXTURE = REPO / "tests" / "data" / "static"
GPU_PROVIDERS = {"cuda", "tensorrt"}
CODE_PATHS = ("bench/gpu.py", "runtime/policy", "runtime/artifacts", "runtime/perception", "runtime/memory", "export",
              "models")


def _git() -> dict:
    def run(*cmd: str) -> str:
        try:
            return subprocess.run(["git", "-C", str(REPO), *cmd], capture_output=True, text=True, timeout=10).stdout
        except (OSError, subprocess.SubprocessError):
            return ""

    return {"revision": run("rev-parse", "--short", "HEAD").strip() or "unknown",
            "dirty": bool(run("status", "--porcelain", "--untracked-files=no").strip())}


def device_name(provider: str) -> str:
    """The GPU's name from nvidia-smi on a GPU provider, else the CPU model."""
    if provider in GPU_PROVIDERS:
        try:
            query = ["nvidia-smi", "--query-gpu=name,memory.total,driver_version", "--format=csv,noheader"]
            out = subprocess.run(query, capture_output=True, text=True, timeout=20).stdout.strip()
            if out:
                return out.splitlines()[0]
        except (OSError, subprocess.SubprocessError):
            pass
        return "unknown GPU (nvidia-smi not found)"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def _stats(ms: list[float]) -> dict:
    a = np.asarray(ms, dtype=np.float64)
    return {"p50_ms": float(np.percentile(a, 50)), "p95_ms": float(np.percentile(a, 95)), "n": int(a.size)}


def _timed(fn: Any, repeats: int) -> list[float]:
    fn()  # warm
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def get_build(preset: str, layers: int, quant: str, providers: str, work: Path) -> Path:
    """The build for this run, exported once into `work` (reused while its manifest verifies)."""
    from export.pipeline import export_build
    from runtime.artifacts.manifest import BuildError, load_build

    out = work / f"{preset}-l{layers}-{quant}-{providers.replace(',', '_')}"
    try:
        load_build(out)
        return out
    except BuildError:
        pass
    t0 = time.time()
    export_build(preset, out, quant=quant, force=True, random_init=preset == "paper", llm_layers=layers,
                 providers=providers)
    print(f"  exported {out} in {time.time() - t0:.0f} s", flush=True)
    return out


def bench_decoder(build: Any, sessions: Any, prefill_tokens: int, decode_tokens: int, repeats: int) -> dict:
    """Prefill and per-token decode of the device-resident decoder, and the host-value baseline on the same session."""
    from runtime.policy.decoder import OrtDecoder, ValuesDecoder

    dec_info = build.decoder
    sess = sessions.session("decoder")
    table = np.load(build.path("embed_tokens"), mmap_mode="r")
    rng = np.random.default_rng(0)
    n = min(prefill_tokens, int(dec_info["max_context"]) - decode_tokens - 1)
    prompt = np.asarray(table[rng.integers(0, table.shape[0], n)], dtype=np.float32)
    rows = [np.asarray(table[[int(i)]], dtype=np.float32) for i in rng.integers(0, table.shape[0], decode_tokens)]
    out: dict[str, Any] = {"prompt_tokens": n, "provider": sess.get_providers()[0]}
    for name, cls in (("device_resident", OrtDecoder), ("host_values_baseline", ValuesDecoder)):
        dec = cls(sess, dec_info) if cls is ValuesDecoder else cls(sess, dec_info, reserve_tokens=n + decode_tokens)
        prefill = _timed(lambda d=dec: d.prefill(prompt), repeats)
        dec.prefill(prompt)
        steps = []
        for r in rows:
            t0 = time.perf_counter()
            dec.step(r)
            steps.append((time.perf_counter() - t0) * 1e3)
        out[name] = {"prefill": _stats(prefill), "decode_per_token": _stats(steps)}
    return out


def bench_towers(sessions: Any, repeats: int) -> dict:
    """One view through the memory CLIP and the VLM vision tower."""
    x = np.random.default_rng(1).standard_normal((1, 3, 336, 336)).astype(np.float32)
    out = {}
    for name in ("memory_clip", "vlm_vision"):
        s = sessions.session(name)
        out[name] = {**_stats(_timed(lambda s=s: s.run(None, {"pixel_values": x}), repeats)),
                     "provider": s.get_providers()[0]}
    return out


def bench_steps(build: Any, sessions: Any, steps: int) -> dict:
    """Dry-run steps of the real loop over the static fixture; per-stage p50/p95 (the first step is not counted)."""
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

    memory = Memory(OnnxMemoryNetworks.from_build(build, sessions), get_compat(build.compat))
    perception = Perception(sessions, get_compat(build.compat), overlap=False)
    policy = Policy(build, sessions, PolicyConfig(step_limit=10_000))
    timer, walls, mark = StageTimer(), [], [time.perf_counter()]

    def on_step(record: Any) -> None:
        now = time.perf_counter()
        walls.append((now - mark[0]) * 1e3)
        mark[0] = now

    robot = load_robot_config("sim")
    with ReadAhead(open_recording(FIXTURE), prepare=chain_prepares(perception.prepare, memory.prepare)) as source:
        gate = ObstacleGate(robot.extrinsic.T_base_cam(), step_m=0.25)
        nav = Navigator(source, perception, memory, policy, gate, "go to the table", timer=timer, dry_run=True,
                        on_step=on_step)
        mark[0] = time.perf_counter()
        nav.run(steps + 1, stop_on_action=False)
    stages = timer.summary(skip_steps=1)
    per_step = timer.per_step_ms()
    update = sum((np.asarray(v[1:]) for k, v in per_step.items() if k.startswith("memory_")), np.zeros(len(walls) - 1))
    return {"steps": len(walls) - 1, "full_step": _stats(walls[1:]), "memory_update": _stats(list(update)),
            "stages": stages}


def run(args: argparse.Namespace) -> dict:
    from runtime.artifacts.manifest import load_build
    from runtime.artifacts.sessions import SessionFactory

    primary = args.providers.split(",")[0].strip()
    results: dict[str, Any] = {
        "command": " ".join([Path(sys.executable).name, "-m", "bench.gpu", *sys.argv[1:]]),
        "git": _git(), "device": device_name(primary), "providers": args.providers, "preset": args.preset,
        "decoder_layers": args.layers, "goals": {"full_step_ms_p50": 300.0, "int4_decode_ms_per_token": 15.0},
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "load_before": os.getloadavg()[0]},
        "builds": {},
    }
    cpu0 = cpu_snapshot()
    for quant in [q.strip() for q in args.quants.split(",") if q.strip()]:
        given = dict(kv.split("=", 1) for kv in args.build) if args.build else {}
        path = Path(given[quant]) if quant in given else get_build(args.preset, args.layers, quant, args.providers,
                                                                   args.work)
        build = load_build(path)
        sessions = SessionFactory(build, providers=[p.strip() for p in args.providers.split(",")])
        r = {"build": str(path), "formats": {k: v["recipe"] for k, v in build.manifest.get("formats", {}).items()},
             "decoder": bench_decoder(build, sessions, args.prefill_tokens, args.decode_tokens, args.repeats),
             "towers": bench_towers(sessions, args.repeats), "loop": bench_steps(build, sessions, args.steps)}
        results["builds"][quant] = r
        d = r["decoder"]["device_resident"]
        print(f"{quant}: prefill {d['prefill']['p50_ms']:.1f} ms ({r['decoder']['prompt_tokens']} tok), decode "
              f"{d['decode_per_token']['p50_ms']:.2f} ms/tok (host-values baseline "
              f"{r['decoder']['host_values_baseline']['decode_per_token']['p50_ms']:.2f}), CLIP "
              f"{r['towers']['memory_clip']['p50_ms']:.1f} ms, memory update {r['loop']['memory_update']['p50_ms']:.1f}"
              f" ms, full step {r['loop']['full_step']['p50_ms']:.1f} ms p50 / {r['loop']['full_step']['p95_ms']:.1f}"
              f" p95", flush=True)
    results["machine"]["others_share"] = others_share(cpu0)
    results["machine"]["load_after"] = os.getloadavg()[0]
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="paper", help="paper (default; random weights at real widths) or tiny")
    parser.add_argument("--layers", type=int, default=32, help="decoder layers (32 = Phi-3-mini's full depth)")
    parser.add_argument("--quants", default="fp16,int4", help="builds to time, comma separated")
    parser.add_argument("--providers", default="cuda", help="providers, comma separated (cuda, tensorrt,cuda, cpu)")
    parser.add_argument("--prefill-tokens", type=int, default=800)
    parser.add_argument("--decode-tokens", type=int, default=32, help="timed single-token decode calls")
    parser.add_argument("--repeats", type=int, default=5, help="timed prefills and tower runs")
    parser.add_argument("--steps", type=int, default=10, help="timed loop steps (after one warm-up step)")
    parser.add_argument("--work", type=Path, default=REPO / "build" / "bench-gpu", help="where builds are exported")
    parser.add_argument("--build", action="append", metavar="QUANT=PATH", help="use this build instead of exporting")
    parser.add_argument("--out", type=Path, help="default bench/results/gpu.json on a GPU, gpu-cpu-check.json else")
    args = parser.parse_args(argv)
    on_gpu = args.providers.split(",")[0].strip() in GPU_PROVIDERS
    out = args.out or RESULTS / ("gpu.json" if on_gpu else "gpu-cpu-check.json")
    if out.name == "gpu.json" and not on_gpu:
        parser.error("gpu.json holds GPU measurements only; pass another --out for a run on the CPU")
    bench_run = BenchRun.start()
    results = run(args)
    out.parent.mkdir(parents=True, exist_ok=True)
    bench_run.write(out, results, CODE_PATHS)  # adds `provenance` (git state, code paths, machine, versions)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
