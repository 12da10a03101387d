"""Helpers shared by the benchmarks: one definition of how a latency is measured and of what a result records.

Every bench writes its JSON through `BenchRun.write`, which adds a `provenance` block: the git revision and whether
the tree was dirty (so `tests/test_bench_provenance.py` can tell a result that predates the code it times), the
command line, the UTC time, the machine (CPU model, the instruction-set flags that pick different kernels, cores,
load before and after) and the versions of numpy and onnxruntime. A figure without its machine cannot be compared.

    CODE_PATHS = ("bench/safety.py", "runtime/safety")   # the code the numbers time (files or folders)
    run = BenchRun.start()            # before the timed work: records load and time
    ...                               # measure
    run.write("safety", result, CODE_PATHS)   # -> bench/results/safety.json, with result["provenance"]

`code_paths` is what the staleness test checks: a committed result fails it once a later commit touches one of
those paths (rerun the bench and commit its JSON). Run benches on a committed tree: a dirty result fails it too.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from formats.files import atomic_write_json

REPO = Path(__file__).resolve().parents[1]
RESULTS_DIR = REPO / "bench" / "results"

# CPU flags that change which kernels numpy/onnxruntime pick (and so the numbers); recorded when present.
KERNEL_FLAGS = ("avx", "avx2", "fma", "f16c", "avx512f", "avx512bw", "avx512_vnni", "avx512_bf16", "avx512_fp16",
                "amx_tile", "amx_bf16", "amx_int8", "avx_vnni", "neon", "asimd", "sve")
# Packages whose version is recorded when installed (no import: only package metadata is read).
VERSIONED = ("numpy", "onnxruntime", "scipy", "opencv-python-headless", "tokenizers")


def p50_ms(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of `fn()` in ms over `repeats` timed calls, after one untimed warm-up call."""
    return percentiles_ms(fn, repeats)["p50"]


def percentiles_ms(fn: Callable[[], object], repeats: int, warmup: int = 1) -> dict[str, float]:
    """p50 and p95 wall time of `fn()` in ms over `repeats` timed calls, after `warmup` untimed calls."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return summary_ms(ts)


def summary_ms(seconds: Iterable[float]) -> dict[str, float]:
    """p50/p95/max in ms and the count of a list of durations given in seconds."""
    a = np.asarray(list(seconds), dtype=float) * 1e3
    if a.size == 0:
        return {"p50": float("nan"), "p95": float("nan"), "max": float("nan"), "n": 0}
    return {"p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95)), "max": float(a.max()),
            "n": int(a.size)}


def cpu_snapshot() -> tuple[float, float, float]:
    """(machine busy CPU-seconds, this process's CPU-seconds, wall time) to estimate other processes' load."""
    try:
        fields = [float(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
        busy = (sum(fields) - fields[3] - fields[4]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        busy = float("nan")
    t = os.times()
    return busy, t.user + t.system, time.time()


def others_share(start: tuple[float, float, float]) -> float:
    """Share of all CPUs that other processes used since `start` (0 = idle machine apart from this benchmark)."""
    busy, own, wall = cpu_snapshot()
    return max(0.0, ((busy - start[0]) - (own - start[1])) / max(1e-9, (wall - start[2]) * (os.cpu_count() or 1)))


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=30, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout


def git_state() -> dict[str, Any]:
    """HEAD's revision and the paths that differ from it (bench/results/ excluded: a bench run writes there)."""
    rev = (_git("rev-parse", "HEAD") or "").strip() or None
    status = _git("status", "--porcelain") or ""
    paths = sorted({line[3:].strip() for line in status.splitlines() if line[3:].strip()})
    changed = [p for p in paths if not p.startswith("bench/results/")]
    return {"git_rev": rev, "dirty": bool(changed), "dirty_paths": changed[:50]}


def cpu_info() -> dict[str, Any]:
    """CPU model, the kernel-relevant ISA flags present, logical cores and the cores this process may use."""
    model, flags = platform.processor() or platform.machine(), set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip().lower()
            if key in ("model name", "hardware") and model in ("", platform.machine(), platform.processor()):
                model = value.strip()
            elif key in ("flags", "features") and not flags:
                flags = set(value.split())
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count()
    return {"model": model, "kernel_flags": [f for f in KERNEL_FLAGS if f in flags], "cores": os.cpu_count(),
            "usable_cores": usable}


def versions(extra: Iterable[str] = ()) -> dict[str, str | None]:
    """Installed versions of the packages that set the numbers (None where not installed)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in (*VERSIONED, *extra):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def load_now() -> dict[str, float]:
    """1-minute load average and the number of cores, so the load reads as a share."""
    try:
        load1 = os.getloadavg()[0]
    except OSError:
        load1 = float("nan")
    return {"loadavg_1m": round(load1, 2), "cores": os.cpu_count() or 1}


def repo_relative(arg: str) -> str:
    """An absolute path inside the repository as a path relative to it (`python -m bench.x` puts the script's
    absolute path in argv[0]), so the provenance reads the same on every checkout; anything else unchanged."""
    p = Path(arg)
    if not p.is_absolute():
        return arg
    try:
        return p.resolve().relative_to(REPO).as_posix()
    except ValueError:
        return arg


@dataclass
class BenchRun:
    """One benchmark run: started before the timed work, written once at the end with its provenance."""

    started_utc: str
    load_before: dict[str, float]
    argv: list[str]
    _cpu0: tuple[float, float, float] = field(repr=False)
    _t0: float = field(repr=False)

    @classmethod
    def start(cls, argv: list[str] | None = None) -> BenchRun:
        """Record the time, the command line and the machine's load before the timed work begins."""
        return cls(started_utc=datetime.now(UTC).isoformat(timespec="seconds"), load_before=load_now(),
                   argv=list(sys.argv if argv is None else argv), _cpu0=cpu_snapshot(), _t0=time.perf_counter())

    def provenance(self, code_paths: Iterable[str] = (), extra_versions: Iterable[str] = ()) -> dict[str, Any]:
        """The provenance block: git state, timed code, command, times, machine, load before/after, versions."""
        paths = sorted(set(code_paths))
        missing = [p for p in paths if not (REPO / p).exists()]
        if missing:
            raise ValueError(f"code_paths not in the repository: {', '.join(missing)}")
        return {
            **git_state(),
            "code_paths": paths,
            "command": " ".join([Path(sys.executable).name, *map(repo_relative, self.argv)]),
            "started_utc": self.started_utc,
            "wall_s": round(time.perf_counter() - self._t0, 1),
            "machine": {**cpu_info(), "platform": platform.platform(), "load_before": self.load_before,
                        "load_after": load_now(), "others_cpu_share": round(others_share(self._cpu0), 3)},
            "versions": versions(extra_versions),
        }

    def write(self, name_or_path: str | Path, result: dict[str, Any], code_paths: Iterable[str] = (),
              extra_versions: Iterable[str] = ()) -> Path:
        """Add `provenance` to `result` and write it to bench/results/<name>.json (or the given path) atomically.

        `code_paths` (repo-relative files or folders) is the code the numbers time, for the staleness test: a
        result written without them fails that test with a message saying so.
        """
        path = Path(name_or_path)
        if path.suffix != ".json":
            path = RESULTS_DIR / f"{name_or_path}.json"
        result["provenance"] = self.provenance(code_paths, extra_versions)
        return atomic_write_json(path, result)
