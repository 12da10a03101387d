"""Stage timers: summary statistics, Chrome trace format and the PNG chart."""

from __future__ import annotations

import json

import cv2
import numpy as np

from runtime.profiling import StageTimer


def test_summary_uses_per_step_sums_and_shares() -> None:
    t = StageTimer()
    for step in range(4):
        t.add("clip", 0.0, 0.010 * (step + 1))  # 10, 20, 30, 40 ms
        t.add("decode", 0.0, 0.005)
        t.add("decode", 0.0, 0.005)  # two decode calls in one step count as 10 ms
        t.next_step()
    s = t.summary()
    assert s["clip"]["p50_ms"] == np.percentile([10, 20, 30, 40], 50)
    assert s["clip"]["max_ms"] == 40
    assert abs(s["decode"]["p50_ms"] - 10) < 1e-9
    assert abs(s["clip"]["share"] - 100 / 140) < 1e-9
    assert list(s) == ["clip", "decode"]
    assert "clip" in t.format_table()


def test_skip_steps_drops_warmup() -> None:
    t = StageTimer()
    t.add("prefill", 0.0, 5.0)  # a slow first step
    t.next_step()
    t.add("prefill", 0.0, 0.1)
    assert t.summary(skip_steps=1)["prefill"]["max_ms"] == 100.0


def test_stage_context_records_even_on_error(tmp_path) -> None:
    t = StageTimer()
    try:
        with t.stage("memory"):
            raise ValueError("boom")
    except ValueError:
        pass
    assert [s.stage for s in t.spans] == ["memory"]
    trace = json.loads(t.write_chrome_trace(tmp_path / "trace.json").read_text())
    (ev,) = trace["traceEvents"]
    assert ev["ph"] == "X" and ev["name"] == "memory" and ev["dur"] >= 0 and ev["args"]["step"] == 0


def test_png_chart_is_a_readable_image(tmp_path) -> None:
    t = StageTimer()
    for _ in range(5):
        t.add("a", 0.0, 0.01)
        t.add("b", 0.0, 0.02)
        t.next_step()
    img = cv2.imread(str(t.write_png(tmp_path / "chart.png")))
    assert img is not None and img.shape == (480, 960, 3)
    assert (img < 250).any(), "chart drew nothing"
