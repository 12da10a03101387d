"""Fuzz the config parsers: robot files (type changes in the parsed tree, damaged TOML text) and build manifests
(type changes anywhere in manifest.json, through `dynam3d verify` and `load_build`).

Property: a project error (or success), never another exception, and no file changed.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from runtime import cli
from runtime.artifacts.manifest import load_build
from runtime.config.robot import ROBOTS_DIR, load_robot_config, robot_config_from_dict
from runtime.errors import EXIT_BUG, Dynam3DError
from tests import fuzzing


def _property(failures: list, seed: str, fn) -> None:
    try:
        fn()
    except Dynam3DError:
        pass
    except Exception as exc:
        failures.append(f"{seed}: {type(exc).__name__}: {exc}")


@pytest.mark.parametrize("robot", ["scout_mini_d435i", "sim"])
def test_fuzz_robot_file_types(robot):
    data = tomllib.loads((ROBOTS_DIR / f"{robot}.toml").read_text())
    failures: list[str] = []
    for seed, rng in fuzzing.rngs(f"robot-{robot}"):
        _property(failures, seed, lambda rng=rng, seed=seed: robot_config_from_dict(fuzzing.change_types(data, rng, 3),
                                                                      where=seed))
    assert not failures, "\n".join(failures[:10])


def test_fuzz_robot_file_text(tmp_path):
    text = (ROBOTS_DIR / "scout_mini_d435i.toml").read_text()
    path = tmp_path / "r.toml"
    failures: list[str] = []
    for seed, rng in fuzzing.rngs("robot-text"):
        path.write_text(fuzzing.mutate_text(text, rng))
        before = fuzzing.snapshot(path)
        _property(failures, seed, lambda: load_robot_config(path))
        if fuzzing.snapshot(path) != before:
            failures.append(f"{seed}: the robot file was changed")
    assert not failures, "\n".join(failures[:10])


@pytest.fixture()
def build(tiny_build, tmp_path) -> Path:
    root = tmp_path / "tiny"
    root.mkdir()
    for f in tiny_build.iterdir():
        if f.name != "manifest.json":
            (root / f.name).symlink_to(f)
    return root


def test_fuzz_manifest(build, capsys):
    manifest = json.loads((Path(build).resolve() / "decoder.onnx").resolve().parent.joinpath("manifest.json")
                          .read_text())
    mpath = build / "manifest.json"
    failures: list[str] = []
    for seed, rng in fuzzing.rngs("manifest", max(4, fuzzing.CASES // 3)):
        mpath.write_text(json.dumps(fuzzing.change_types(manifest, rng, 3)))
        before = fuzzing.snapshot(build)
        _property(failures, seed, lambda: load_build(build, verify=False))
        rc = cli.main(["verify", str(build)])
        err = capsys.readouterr().err
        if rc == EXIT_BUG:
            failures.append(f"{seed}: verify crashed: {err.strip().splitlines()[-2:]}")
        if fuzzing.snapshot(build) != before:
            failures.append(f"{seed}: a build file was changed")
    assert not failures, "\n".join(failures[:10])


def test_fuzz_memory_limits_from_a_robot_header():
    """The `[memory]` section a robot sends with its frames is network input to `dynam3d serve`: any value of any
    type in it is a ConfigError (refused to that robot) or valid bounds, never another exception."""
    import numpy as np

    from runtime.memory.density import superseded
    from runtime.memory.index import VoxelIndex
    from runtime.memory.store import PatchStore
    from runtime.remote.robots import parse_memory_limits

    def accepted_bounds_run(raw) -> None:  # what it parses to must also run: one density-bound update's arithmetic
        cfg = parse_memory_limits(raw).memory_config(8)
        if cfg.max_points_per_voxel is not None:
            store, index = PatchStore(8, 4), VoxelIndex(cfg.index_voxel_m)
            slots = store.insert(np.zeros((3, 3), np.float32), np.zeros(3), np.zeros(3), np.zeros((3, 8)), seq=0)
            index.insert(slots, index.codes_of(store.positions[slots]), store.positions[slots])
            superseded(store, index, np.zeros((2, 3), np.float32), cfg.density_voxel_m, cfg.max_points_per_voxel)

    section = tomllib.loads((ROBOTS_DIR / "scout_mini_d435i.toml").read_text())["memory"]
    failures: list[str] = []
    for seed, rng in fuzzing.rngs("memory-limits"):
        changed = fuzzing.change_types(section, rng, 2)
        _property(failures, seed, lambda changed=changed: accepted_bounds_run(changed))
    for value in fuzzing.ODD_VALUES:  # the whole section replaced by an odd value, or one key set to it
        _property(failures, repr(value), lambda value=value: accepted_bounds_run(value))
        for key in section:
            _property(failures, f"{key}={value!r}", lambda key=key, value=value: accepted_bounds_run({key: value}))
    assert not failures, "\n".join(failures[:10])
