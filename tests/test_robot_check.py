"""`dynam3d robot check`: the shipped files (template and Kobuki included) pass; a bad file exits 1 naming the key."""

from __future__ import annotations

import pytest

from runtime.config.robot import ROBOTS_DIR
from runtime.config.robot_report import report, unit_of
from tests.test_loop_cli import _cli


@pytest.mark.parametrize("name", sorted(p.stem for p in ROBOTS_DIR.glob("*.toml")))
def test_every_shipped_robot_file_passes(name) -> None:
    lines, problems = report(name)
    assert problems == [], problems
    text = "\n".join(lines)
    assert "mount: the camera sees the floor from" in text and "gentle limits" in text and "body:" in text


def test_template_and_kobuki_files_exist_and_pass_on_the_cli() -> None:
    for name in ("template", "kobuki"):
        out = _cli("robot", "check", str(ROBOTS_DIR / f"{name}.toml"), timeout=60)
        assert out.returncode == 0, out.stderr
        assert "ok: the robot file is valid" in out.stdout
    out = _cli("robot", "check", "kobuki", timeout=60)
    assert "[base] backend = 'kobuki'  (file)" in out.stdout and "[base] channel = '/dev/kobuki'  (file)" in out.stdout


def test_every_key_is_listed_with_unit_and_origin(tmp_path) -> None:
    path = tmp_path / "r.toml"
    path.write_text('[camera]\nfps = 15\nfx_px = 640.0\nfy_px = 640.0\n[extrinsic]\nrpy_rad = [0.0, 0.3, 0.0]\n')
    lines, problems = report(path)
    assert problems == []
    assert "  [camera] fps = 15 Hz  (file)" in lines
    assert "  [camera] fx_px = 640 px  (file)" in lines
    assert "  [camera] color_width = 640 px  (default)" in lines
    assert "  [safety] stop_distance_m = 0.25 m  (default)" in lines
    assert "  [extrinsic] rpy_rad = [0, 0.3, 0] rad  (file)" in lines
    assert unit_of("max_linear_accel_mps2") == "m/s^2" and unit_of("max_angular_radps") == "rad/s"


def test_focal_length_changes_the_blind_zone(tmp_path) -> None:
    def blind(fx: float) -> float:
        path = tmp_path / f"f{fx}.toml"
        path.write_text(f'[camera]\nfx_px = {fx}\nfy_px = {fx}\n[extrinsic]\nrpy_rad = [0.0, 0.2, 0.0]\n')
        line = next(x for x in report(path)[0] if x.startswith("mount:"))
        return float(line.split("from ")[1].split(" m")[0])

    assert blind(400.0) < blind(615.0)  # a wider lens (shorter focal length) sees the floor nearer


def test_a_level_camera_fails_naming_the_key(tmp_path) -> None:
    path = tmp_path / "level.toml"
    path.write_text((ROBOTS_DIR / "sim.toml").read_text().replace("[0.0, 0.25, 0.0]", "[0.0, 0.0, 0.0]"))
    before = path.read_text()
    out = _cli("robot", "check", str(path), timeout=60)
    assert out.returncode == 1
    assert "[extrinsic] rpy_rad" in out.stderr and "accept_blind_zone" in out.stderr and "ok:" not in out.stdout
    assert path.read_text() == before


@pytest.mark.parametrize("text,key", [
    ("[base]\nlimits = { max_linear_mps = 9.0 }\n", "max_linear_mps = 9.0"),
    ("[camera]\nfx_px = -1.0\n", "fx_px"),
    ("[body]\nlenght_m = 0.5\n", "lenght_m"),
    ("[base]\narm_at_start = 1\n", "arm_at_start"),
])
def test_bad_values_exit_1_naming_the_key(tmp_path, text, key) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = _cli("robot", "check", str(path), timeout=60)
    assert out.returncode == 1, out.stdout + out.stderr
    assert key in out.stderr and str(path) in out.stderr and "Traceback" not in out.stderr


def test_from_camera_without_a_camera_says_what_to_do() -> None:
    out = _cli("robot", "check", "scout_mini_d435i", "--from-camera", timeout=60)
    assert out.returncode == 1
    assert "--from-camera" in out.stderr and "fx_px" in out.stderr
