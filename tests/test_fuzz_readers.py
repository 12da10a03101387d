"""Fuzz the recording readers and the memory file: random truncations, byte flips and non-finite tokens.

Property: opening and reading all frames either works or raises a project error (`Dynam3DError`), never another
exception, and no file is changed. `DYNAM3D_FUZZ_CASES` (tests/fuzzing.py) scales the number of cases.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import pytest

from runtime.errors import Dynam3DError
from runtime.frames.calibration import Calibration
from runtime.sources.mcap_recording import McapRecording, McapWriter
from runtime.sources.tum import TumFolder
from tests import fuzzing
from tests.conftest import DATA

FRAMES = 5


@pytest.fixture(autouse=True)
def _quiet(caplog):
    caplog.set_level(logging.ERROR)


@pytest.fixture(scope="module")
def tum(tmp_path_factory) -> Path:
    """The static fixture cut to its first frames (indexes shortened; pose files whole)."""
    root = tmp_path_factory.mktemp("fuzz") / "tum"
    shutil.copytree(DATA / "static", root)
    for name in ("rgb.txt", "depth.txt", "mask.txt"):
        lines = (root / name).read_text().splitlines()
        head = [x for x in lines if x.startswith("#")]
        body = [x for x in lines if x and not x.startswith("#")][:FRAMES]
        (root / name).write_text("\n".join(head + body) + "\n")
    return root


def _read_all(source) -> int:
    with source:
        return sum(1 for _ in source)


def _check(failures: list, seed: str, fn, paths: list[Path]) -> None:
    before = [fuzzing.snapshot(p) for p in paths]
    try:
        fn()
    except Dynam3DError:
        pass
    except Exception as exc:  # the property: nothing but project errors
        failures.append(f"{seed}: {type(exc).__name__}: {exc}")
    if [fuzzing.snapshot(p) for p in paths] != before:
        failures.append(f"{seed}: a file was changed")


def test_fuzz_tum_folder(tum):
    texts = ["rgb.txt", "depth.txt", "groundtruth.txt", "odometry.txt", "mask.txt", "calibration.json"]
    images = sorted((tum / "depth").iterdir())[:FRAMES] + sorted((tum / "rgb").iterdir())[:FRAMES]
    failures: list[str] = []
    for seed, rng in fuzzing.rngs("tum"):
        target = tum / rng.choice(texts) if rng.random() < 0.75 else rng.choice(images)
        original = target.read_bytes()
        if target.suffix == ".png":
            damaged = fuzzing.truncate(original, rng) if rng.random() < 0.5 else fuzzing.flip(original, rng)
        else:
            damaged = fuzzing.mutate_text(original.decode(), rng).encode()
        target.write_bytes(damaged)
        try:
            _check(failures, f"{seed} ({target.name})", lambda: _read_all(TumFolder(tum, min_valid_depth=0.01)),
                   [tum])
        finally:
            target.write_bytes(original)
    assert not failures, "\n".join(failures[:10])


def test_fuzz_calibration_types(tum):
    d = json.loads((tum / "calibration.json").read_text())
    failures: list[str] = []
    for seed, rng in fuzzing.rngs("calibration"):
        changed = fuzzing.change_types(d, rng)
        _check(failures, seed, lambda c=changed, s=seed: Calibration.from_dict(c, where=s), [])
    assert not failures, "\n".join(failures[:10])


@pytest.fixture(scope="module")
def mcap(tum, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("fuzz") / "r.mcap"
    src = TumFolder(tum)
    with McapWriter(path, T_base_cam=src.calibration.T_base_cam, chunk_size=32 * 1024) as w:
        for i in range(FRAMES):
            w.write_frame(src.frame(i))
    return path


def test_fuzz_mcap(mcap, tmp_path):
    original = mcap.read_bytes()
    bad = tmp_path / "bad.mcap"
    failures: list[str] = []
    for seed, rng in fuzzing.rngs("mcap"):
        bad.write_bytes(fuzzing.truncate(original, rng) if rng.random() < 0.5 else fuzzing.flip(original, rng))
        _check(failures, seed, lambda: _read_all(McapRecording(bad, min_valid_depth=0.01)), [bad])
    assert not failures, "\n".join(failures[:10])


def test_fuzz_memory_file(tmp_path):
    from runtime.memory import Memory, MemoryConfig
    from tests import test_memory_support as support

    mem = Memory(support.OracleNetworks(16), "paper", MemoryConfig(feature_dim=16))
    for i in range(2):
        pose = support.pose_looking(0.2 * i, 0, 1.0, yaw=0.5 * i, pitch_down=0.3)
        frame = support.make_frame(support.room_boxes(), pose, i)
        labels = support.cell_labels(frame)
        mem.update(frame, support.onehot_features(labels, 16), labels)
    original = mem.save(tmp_path / "m.d3m").read_bytes()
    bad = tmp_path / "bad.d3m"
    failures: list[str] = []
    for seed, rng in fuzzing.rngs("d3m"):
        bad.write_bytes(fuzzing.truncate(original, rng) if rng.random() < 0.5 else fuzzing.flip(original, rng, 2))
        fresh = Memory(support.OracleNetworks(16), "paper", MemoryConfig(feature_dim=16))
        _check(failures, seed, lambda fresh=fresh: fresh.load(bad), [bad])
        if fresh.store.n_alive:
            failures.append(f"{seed}: a damaged file was loaded")
    assert not failures, "\n".join(failures[:10])


@pytest.fixture(scope="module")
def ros_bags(tum, tmp_path_factory) -> dict[str, Path]:
    """The fixture's first frames as ROS 2 bags (realsense-ros topics, tf; tests/bag_fixtures.py), MCAP and sqlite3."""
    import numpy as np

    from tests import bag_fixtures

    src = TumFolder(tum)
    T_base_cam = src.calibration.T_base_cam
    frames = [src.frame(i) for i in range(FRAMES)]
    for f in frames:
        f.T_world_base = f.T_world_cam @ np.linalg.inv(T_base_cam)
        f.stamp_s += bag_fixtures.STAMP_OFFSET_S
    root = tmp_path_factory.mktemp("fuzz")
    return {storage: bag_fixtures.write_bag(root / storage, frames, T_base_cam, storage=storage)
            for storage in ("mcap", "sqlite3")}


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_fuzz_ros_bag(ros_bags, storage, tmp_path):
    from runtime.sources.ros_bag import RosBag

    bag = tmp_path / "bag"
    shutil.copytree(ros_bags[storage], bag)
    (target,) = [p for p in bag.iterdir() if p.name != "metadata.yaml"]
    originals = {p: p.read_bytes() for p in bag.iterdir()}
    assert _read_all(RosBag(bag)) == FRAMES
    failures: list[str] = []
    for seed, rng in fuzzing.rngs(f"rosbag-{storage}"):
        victim = bag / "metadata.yaml" if rng.random() < 0.2 else target
        data = originals[victim]
        if victim.suffix == ".yaml":
            damaged = fuzzing.mutate_text(data.decode(), rng).encode()
        else:
            damaged = fuzzing.truncate(data, rng) if rng.random() < 0.5 else fuzzing.flip(data, rng)
        victim.write_bytes(damaged)
        try:
            _check(failures, f"{seed} ({victim.name})", lambda: _read_all(RosBag(bag, min_valid_depth=0.01)), [bag])
            _check(failures, f"{seed} ({victim.name}, bare file)", lambda: _read_all(RosBag(target)), [bag])
        finally:
            victim.write_bytes(data)
    assert not failures, "\n".join(failures[:10])
