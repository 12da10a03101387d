"""The view's rate cap: the newest step replaces one not drawn yet (counted), draws are spaced by 1/max_hz, and the
last step is always drawn: at close, and once the robot stops. No assertion depends on how fast the machine is."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from runtime.errors import ConfigError
from runtime.loop.viz_rate import LatestSlot, RateCappedWorker


def test_the_slot_keeps_the_newest_and_spaces_draws_by_the_rate() -> None:
    slot = LatestSlot(max_hz=4.0)  # one draw per 0.25 s
    assert slot.due_in_s(0.0) is None, "nothing pending: nothing to draw"
    slot.offer("step 0")
    assert slot.due_in_s(10.0) == 0.0, "the first step is drawn at once"
    assert slot.take(10.0) == "step 0"
    for i in (1, 2, 3):
        slot.offer(f"step {i}")
    assert slot.coalesced == 2, "steps 1 and 2 were replaced before their turn"
    assert slot.due_in_s(10.1) == pytest.approx(0.15), "not before 0.25 s after the last draw began"
    assert slot.due_in_s(10.3) == 0.0
    assert slot.take(10.3) == "step 3" and not slot.pending
    with pytest.raises(LookupError):
        slot.take(11.0)
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="max_hz must be a positive number"):
            LatestSlot(bad)


def test_a_busy_view_draws_only_the_newest_step_and_draws_it_at_close() -> None:
    started, release = threading.Event(), threading.Event()
    drawn: list[int] = []

    def draw(item: int) -> None:
        started.set()
        release.wait(10)
        drawn.append(item)

    worker = RateCappedWorker(draw, max_hz=1e-3)  # one draw per 1000 s: only the first and the one at close
    worker.submit(0)
    assert started.wait(10), "the first step is drawn at once"
    t0 = time.perf_counter()
    assert all(worker.submit(i) for i in range(1, 10))
    assert time.perf_counter() - t0 < 0.5, "submit never waits for the drawing thread"
    release.set()
    worker.close()
    assert drawn == [0, 9], "the newest step replaced 1..8; close drew it without waiting for its turn"
    stats = worker.stats()
    assert {k: stats[k] for k in ("submitted", "logged", "dropped", "failed")} == {
        "submitted": 10, "logged": 2, "dropped": 8, "failed": 0}


def test_once_the_robot_stops_its_last_step_is_drawn_without_a_close() -> None:
    drawn: list[int] = []
    worker = RateCappedWorker(drawn.append, max_hz=20.0)
    for i in range(50):
        worker.submit(i)
    deadline = time.monotonic() + 10.0
    while (not drawn or drawn[-1] != 49) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert drawn and drawn[-1] == 49, "the view caught up with the last step on its own"
    assert drawn == sorted(drawn) and worker.logged + worker.dropped == 50
    worker.close()
    assert drawn[-1] == 49 and worker.logged == len(drawn)


def test_a_failing_draw_is_counted_and_the_next_step_is_drawn() -> None:
    drawn: list[int] = []

    def draw(item: int) -> None:
        if item == 0:
            raise ValueError("bad image")
        drawn.append(item)

    worker = RateCappedWorker(draw, max_hz=1e-3)
    worker.submit(0)
    deadline = time.monotonic() + 10.0
    while worker.failed == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    worker.submit(1)
    worker.close()
    assert drawn == [1] and worker.stats()["failed"] == 1


def test_the_run_view_draws_its_last_step_and_counts_the_ones_it_skipped(tmp_path: Path) -> None:
    pytest.importorskip("rerun", reason="needs the [viz] extra")
    from rerun.chunk import RrdReader

    from runtime.loop.viz import RerunViz
    from tests.test_loop_viz import _memory

    mem, frame = _memory()
    with pytest.raises(ConfigError, match="--viz-hz must be a positive number"):
        RerunViz(tmp_path / "bad.rrd", max_hz=0.0)
    assert not (tmp_path / "bad.rrd").exists()
    viz = RerunViz(tmp_path / "viz.rrd", max_hz=1e-3)
    for i in range(6):
        viz.log_step(i, frame, mem, f"step {i} action")
    viz.close()
    stats = viz.stats()
    assert stats["submitted"] == 6 and stats["logged"] + stats["dropped"] == 6 and stats["failed"] == 0
    assert 1 <= stats["logged"] <= 2, "at most the first step and the last"
    texts = [str(c) for c in RrdReader(tmp_path / "viz.rrd").stream() if c.entity_path == "/log/decision"]
    assert any("step 5 action" in t for t in texts), "the last step is in the recording"


def test_viz_hz_on_the_command_line_must_be_a_positive_rate(capsys: pytest.CaptureFixture[str]) -> None:
    import argparse

    from runtime.commands.loop_args import add_viz_arguments

    parser = argparse.ArgumentParser(prog="dynam3d run")
    add_viz_arguments(parser)
    assert parser.parse_args(["--viz", "web", "--viz-hz", "0.5"]).viz_hz == 0.5
    assert parser.parse_args(["--viz"]).viz_hz == 4.0
    for bad in ("0", "-2", "inf", "fast"):
        with pytest.raises(SystemExit) as exit_info:
            parser.parse_args(["--viz", "--viz-hz", bad])
        assert exit_info.value.code == 2
        assert "--viz-hz" in capsys.readouterr().err


def test_a_drawing_process_that_dies_costs_the_run_nothing(tmp_path: Path) -> None:
    pytest.importorskip("rerun", reason="needs the [viz] extra")
    from runtime.loop.viz import RerunViz
    from tests.test_loop_viz import _memory

    mem, frame = _memory()
    viz = RerunViz(tmp_path / "viz.rrd", max_hz=1000.0)
    viz.proc.kill()
    viz.proc.wait(10)
    for i in range(3):
        assert viz.log_step(i, frame, mem, "stop.") is True, "the loop's hand-over never fails"
    deadline = time.monotonic() + 10.0
    while viz.worker.failed == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    viz.close()  # no exception: the end of the view is reported, not raised
    stats = viz.stats()
    assert stats["failed"] >= 1 and stats["submitted"] == 3 and stats["draw_cpu_ms_mean"] is None
