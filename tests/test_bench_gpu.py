"""bench/gpu.py runs end to end on the CPU provider (tiny preset, a few steps) into a temporary file, and never
writes gpu.json from a CPU run (issue 20)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench import gpu


def test_bench_gpu_runs_tiny_on_cpu(tiny_fp16_build: Path, tmp_path: Path) -> None:
    build = tiny_fp16_build
    out = tmp_path / "gpu-cpu-check.json"
    assert gpu.main(["--preset", "tiny", "--layers", "2", "--quants", "fp16", "--build", f"fp16={build}",
                     "--providers", "cpu", "--steps", "1", "--repeats", "1", "--prefill-tokens", "40",
                     "--decode-tokens", "3", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["device"] and r["providers"] == "cpu" and r["git"]["revision"]
    assert r["provenance"]["git_rev"] and "bench/gpu.py" in r["provenance"]["code_paths"]
    b = r["builds"]["fp16"]
    assert b["formats"]["decoder"] == "fp16"
    dec = b["decoder"]
    assert dec["provider"] == "CPUExecutionProvider" and dec["prompt_tokens"] == 40
    for name in ("device_resident", "host_values_baseline"):
        assert dec[name]["decode_per_token"]["n"] == 3 and dec[name]["prefill"]["p50_ms"] > 0
    assert b["towers"]["memory_clip"]["provider"] == "CPUExecutionProvider"
    assert b["loop"]["steps"] == 1 and b["loop"]["full_step"]["p95_ms"] >= b["loop"]["full_step"]["p50_ms"]
    assert b["loop"]["memory_update"]["n"] == 1


def test_a_cpu_run_never_writes_gpu_json(tmp_path: Path) -> None:
    with pytest.raises(SystemExit):
        gpu.main(["--providers", "cpu", "--out", str(tmp_path / "gpu.json")])
    assert list(tmp_path.iterdir()) == []
