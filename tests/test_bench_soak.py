"""bench-soak's paired measurement, on a tiny soak (30 frames, windows of 10) of the real tiny build: the fresh
memory replays the first window exactly (same frames, drift and stamps: the same map state), beside the lived
memory's next frames, interleaved with the first alternating; the goal reads the paired figure, the sequential one is
kept beside it, and each window has a per-stage breakdown."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import bench.soak_paired as paired_mod
from bench.goals import GOALS, judge
from bench.soak import _soak_frame, main

FRAMES, WINDOW = 30, 10


@pytest.fixture(scope="module")
def soak(tmp_path_factory) -> tuple[dict, list[tuple[int, int, float]]]:
    """The soak's JSON and the paired updates in the order they ran: (memory id, frame index, stamp)."""
    out = tmp_path_factory.mktemp("soak") / "soak.json"
    calls: list[tuple[int, int, float]] = []
    real = paired_mod.timed_update

    def spy(memory, frame, feats, segs):
        calls.append((id(memory), frame.index, frame.stamp_s))
        return real(memory, frame, feats, segs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(paired_mod, "timed_update", spy)
        assert main(["--frames", str(FRAMES), "--window", str(WINDOW), "--save-every", "0", "--out", str(out)]) == 0
    return json.loads(out.read_text()), calls


def test_the_replay_is_the_first_window_and_the_lived_memory_goes_on(soak) -> None:
    res, calls = soak
    assert len(calls) == 2 * WINDOW
    fresh_id = calls[0][0]  # frame 0 goes first: the fresh memory
    first = [(k, s) for m, k, s in calls if m == fresh_id]
    last = [(k, s) for m, k, s in calls if m != fresh_id]
    assert [k for k, _ in first] == list(range(WINDOW))
    assert [k for k, _ in last] == list(range(FRAMES, FRAMES + WINDOW))
    # the soak's stamps: 0.1 s a frame from 0.1, accumulated; the lived memory's continue after frame N-1
    assert [s for _, s in first] == pytest.approx([0.1 * (k + 1) for k in range(WINDOW)], abs=1e-9)
    assert [s for _, s in last] == pytest.approx([0.1 * (k + 1) for k in range(FRAMES, FRAMES + WINDOW)], abs=1e-9)
    fresh_first = [m == fresh_id for m, _, _ in calls]
    assert fresh_first == [b for i in range(WINDOW) for b in ((True, False) if i % 2 == 0 else (False, True))]
    check = res["update_ms_paired"]["replay_check"]
    assert check["same_state"] and check["replay"] == check["soak_after_first_window"]
    assert check["replay"]["points"] > 0
    assert res["update_ms_paired"]["frames"] == {"first_1k": [0, WINDOW - 1], "last_1k": [FRAMES, FRAMES + WINDOW - 1]}


def test_the_goal_reads_the_paired_ratio_and_the_sequential_one_is_beside_it(soak) -> None:
    res, _ = soak
    p99 = res["update_ms_p99"]
    paired = res["update_ms_paired"]
    assert p99["first_1k"] == pytest.approx(paired["first_1k"]["p99"], abs=0.01)
    assert p99["last_1k"] == pytest.approx(paired["last_1k"]["p99"], abs=0.01)
    assert p99["ratio"] == pytest.approx(p99["last_1k"] / p99["first_1k"], rel=2e-3)
    assert res["goals"]["update_p99_met"] == (p99["ratio"] <= 1.2)
    seq = res["update_ms_p99_sequential"]
    assert seq["first_1k"] == pytest.approx(res["update_ms_sequential"]["first_1k"]["p99"], abs=0.01)
    assert seq["ratio"] == pytest.approx(seq["last_1k"] / seq["first_1k"], rel=2e-3)
    for window in ("first_1k", "last_1k"):
        for kind in ("update_ms_paired", "update_ms_sequential"):
            s = res[kind][window]
            assert 0 < s["p50"] <= s["p95"] <= s["p99"]
    goal = next(g for g in GOALS if g.id == "soak_update_p99_ratio")
    assert judge(goal, res).value == p99["ratio"]


def test_each_window_has_a_stage_breakdown(soak) -> None:
    res, _ = soak
    for kind in ("update_ms_paired", "update_ms_sequential"):
        for window, stages in res[kind]["stage_ms"].items():
            assert {"cull", "insert", "grouping", "reencode", "zones", "total"} <= set(stages), (kind, window)
            assert all(0 <= v["p50"] <= v["p99"] for v in stages.values())
            # the stages are parts of the update: none exceeds the whole at the same percentile
            assert max(v["p50"] for k, v in stages.items() if k != "total") <= stages["total"]["p50"]
    # stage totals are the updates' own times
    assert res["update_ms_paired"]["stage_ms"]["first_1k"]["total"]["p99"] == pytest.approx(
        res["update_ms_paired"]["first_1k"]["p99"], rel=0.1)


def test_the_replay_check_fails_on_other_frames() -> None:
    """A replay fed other frames (each fixture frame one later) does not reproduce the first window's state."""
    from bench.soak import _fixture_frames
    from runtime.artifacts.manifest import load_build
    from runtime.artifacts.sessions import SessionFactory
    from runtime.compat import get_compat
    from runtime.config.robot import load_robot_config
    from runtime.memory.memory import Memory
    from runtime.memory.onnx_networks import OnnxMemoryNetworks
    from runtime.perception.stage import Perception
    from tools.build_cache import cached_build

    build = load_build(cached_build("tiny"))
    sessions = SessionFactory(build)
    profile = get_compat(build.compat)
    config = load_robot_config("scout_mini_d435i").memory.memory_config(build.feature_dim)
    memory = Memory(OnnxMemoryNetworks.from_build(build, sessions), profile, config)
    with Perception(sessions, profile, overlap=False) as perception:
        fixtures = _fixture_frames(perception)
    stamps = [0.1 * (k + 1) for k in range(WINDOW)]
    for k, s in enumerate(stamps):
        memory.update(*_soak_frame(fixtures, k, s))
    soaked = paired_mod.state(memory)

    def fresh() -> Memory:
        return Memory(memory.networks, profile, config)

    good = paired_mod.paired_windows(memory, fresh, lambda k, s: _soak_frame(fixtures, k, s), stamps, WINDOW, soaked)
    assert good["replay_check"]["same_state"]
    bad = paired_mod.paired_windows(memory, fresh, lambda k, s: _soak_frame(fixtures, k + 1, s), stamps, WINDOW,
                                    soaked)
    assert not bad["replay_check"]["same_state"]


def test_window_flag_is_checked(tmp_path: Path) -> None:
    with pytest.raises(SystemExit, match="--window must be at least 1"):
        main(["--frames", "5", "--window", "0", "--out", str(tmp_path / "s.json")])
    assert not (tmp_path / "s.json").exists()
