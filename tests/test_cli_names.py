"""One name per thing: `--robot` on the commands that read recordings, `--providers` wherever models run; and the
robot file's `[loop] compat` is a real check against the build, not a key that is validated and then ignored."""

from __future__ import annotations

import pytest

from runtime.cli import build_parser, nested_parsers
from runtime.config.robot import ROBOTS_DIR
from tests.test_loop_cli import _cli


def _options(name: str, action: str | None = None) -> set[str]:
    parser = build_parser(name)._defaults["_command_parser"]
    if action is not None:
        parser = next(q for q in nested_parsers(parser) if q.prog.endswith(action))
    return {s for a in parser._actions for s in a.option_strings}


@pytest.mark.parametrize("name", ["run", "profile", "replay", "explore", "record"])
def test_robot_everywhere_a_mounting_matters(name) -> None:
    assert "--robot" in _options(name)


@pytest.mark.parametrize("name,action", [("run", None), ("explore", None), ("serve", None), ("memory", "eval")])
def test_providers_wherever_models_run(name, action) -> None:
    assert "--providers" in _options(name, action)


def test_force_wherever_an_output_is_overwritten() -> None:
    for name, action in (("record", None), ("export-tum", None), ("explore", None), ("calibration", "write"),
                         ("memory", "inspect"), ("memory", "eval")):
        assert "--force" in _options(name, action), name


def test_explore_refuses_to_overwrite_without_force(tmp_path) -> None:
    save = tmp_path / "m.d3m"
    save.write_bytes(b"kept")
    out = _cli("explore", "tests/data/static", "--save", str(save), "--build", "build/test-cache/tiny-fp32",
               timeout=60)
    assert out.returncode == 1 and "--force" in out.stderr and save.read_bytes() == b"kept"


def test_loop_compat_of_the_robot_file_is_checked_against_the_build(tmp_path) -> None:
    robot = tmp_path / "r.toml"
    robot.write_text((ROBOTS_DIR / "sim.toml").read_text() + '\n[loop]\ncompat = "reference"\n')
    runs = tmp_path / "runs"
    out = _cli("run", "--build", "build/test-cache/tiny-fp32", "--source", "sim", "--robot", str(robot),
               "--runs-dir", str(runs), "--no-record", timeout=120)
    assert out.returncode == 1, out.stderr[-1500:]
    assert "[loop] compat" in out.stderr and "paper" in out.stderr and not runs.exists()


def test_robot_of_replay_gives_the_mounting_for_base_poses() -> None:
    import numpy as np

    from runtime.commands.pose_args import robot_T_base_cam

    parser = build_parser("replay")
    with_robot = parser.parse_args(["replay", "tests/data/static", "--robot", "kobuki", "--poses-frame", "base"])
    np.testing.assert_allclose(robot_T_base_cam(with_robot)[:3, 3], [0.05, 0.0, 0.45])
    # without --robot the recording's own T_base_cam is used (calibration.json), not a default robot file's
    assert robot_T_base_cam(parser.parse_args(["replay", "tests/data/static"])) is None
