"""Robot TOML files: shipped ones load, typos and bad values are refused naming the field."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.config.robot import ExtrinsicConfig, load_robot_config
from runtime.errors import ConfigError


@pytest.mark.parametrize("name", ["sim", "scout_mini_d435i"])
def test_shipped_configs_load(name: str) -> None:
    cfg = load_robot_config(name)
    assert cfg.base.backend == "agilex"
    assert cfg.base.base_limits().max_linear_mps > 0


def test_default_extrinsic_looks_forward_from_the_mast() -> None:
    T = ExtrinsicConfig(xyz_m=(0.1, 0.0, 1.25)).T_base_cam()
    # a point 2 m along the optical axis is 2 m ahead of the camera in the base frame, at camera height
    p = T @ np.array([0.0, 0.0, 2.0, 1.0])
    np.testing.assert_allclose(p[:3], [2.1, 0.0, 1.25], atol=1e-12)
    # image right (optical +x) is base right (-y); image down (optical +y) is base down (-z)
    np.testing.assert_allclose(T[:3, :3] @ [1, 0, 0], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3] @ [0, 1, 0], [0, 0, -1], atol=1e-12)


def test_yaw_of_the_camera_turns_its_axis_left() -> None:
    T = ExtrinsicConfig(xyz_m=(0, 0, 1), rpy_rad=(0, 0, np.pi / 2)).T_base_cam()
    np.testing.assert_allclose(T[:3, :3] @ [0, 0, 1], [0, 1, 0], atol=1e-12)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[base]\nbackend = 'roomba'\n", "backend"),
        ("[base]\nlimits = { max_linear_mps = -1 }\n", "max_linear_mps"),
        ("[base]\nlimits = { top_speed = 1 }\n", "top_speed"),
        ("[base]\nlimits_preset = 'tank'\n", "tank"),
        ("[camera]\nfsp = 30\n", "fsp"),
        ("[cameras]\nfps = 30\n", "cameras"),
        ("[loop\n", "not valid TOML"),
        ("[memory]\nmax_points = 100\n", r"\[memory\] max_points must be .* at least one frame of cells"),
        ("[memory]\nmax_points_per_encoding = 0\n", r"\[memory\] max_points_per_encoding"),
        ("[memory]\nmax_points = 1e6\n", "whole number"),
        ("[memory]\nmax_point = 1000\n", "max_point"),
        ("[memory]\nmax_points_per_voxel = 0\n", r"\[memory\] max_points_per_voxel must be None or >= 1"),
        ("[memory]\nmax_points_per_voxel = 2.5\n", r"\[memory\] max_points_per_voxel must be a whole number"),
        ("[memory]\nmax_points_per_voxel = 100000000000000000000\n", r"\[memory\] max_points_per_voxel .* below 2\^31"),
        ("[memory]\ndensity_voxel_m = 0.3\n", r"\[memory\] density_voxel_m \(0.3\) must divide index_voxel_m"),
        ("[memory]\ndensity_voxel_m = 'fine'\n", r"\[memory\] density_voxel_m must be a finite number"),
        ("[memory]\ndensity_voxel_m = nan\n", r"\[memory\] density_voxel_m must be a finite number"),
        ("[memory]\ndensity_voxel_m = -0.25\n", r"\[memory\] density_voxel_m must be > 0"),
        ("[loop]\nprepare_ahead = 'yes'\n", r"\[loop\] prepare_ahead must be true or false"),
    ],
)
def test_bad_files_are_refused(tmp_path, text: str, match: str) -> None:
    p = tmp_path / "robot.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_robot_config(p)


def test_missing_file_lists_shipped_configs(tmp_path) -> None:
    with pytest.raises(ConfigError, match="sim"):
        load_robot_config(tmp_path / "nope.toml")


def test_limits_override_the_bridge_profile() -> None:
    cfg = load_robot_config("scout_mini_d435i")
    assert cfg.base.base_limits().max_linear_mps == 0.4
    assert load_robot_config("sim").base.base_limits().max_linear_mps != 0.4


def test_memory_limits_reach_the_memory(tiny_build) -> None:
    """The robot file's [memory] bounds are what the loop's memory runs with; no section = the reference's (none)."""
    from runtime.artifacts.manifest import load_build
    from runtime.compat import get_compat
    from runtime.loop.app import load_models

    scout = load_robot_config("scout_mini_d435i")
    assert (scout.memory.max_points, scout.memory.max_points_per_encoding) == (500_000, 2048)
    build = load_build(tiny_build)
    models = load_models(build, get_compat(build.compat), memory_limits=scout.memory)
    cfg = models.memory.config
    assert (cfg.feature_dim, cfg.max_points, cfg.max_points_per_encoding) == (build.feature_dim, 500_000, 2048)
    assert (cfg.max_points_per_voxel, cfg.density_voxel_m) == (8, 0.25)
    plain = load_robot_config("sim").memory
    assert plain.memory_config(build.feature_dim).max_points is None


def test_prepare_ahead_is_opt_in(tmp_path) -> None:
    assert load_robot_config("sim").loop.prepare_ahead is False
    p = tmp_path / "robot.toml"
    p.write_text("[loop]\nprepare_ahead = true\n")
    assert load_robot_config(p).loop.prepare_ahead is True
