"""Wrongly typed robot files are refused naming the section and key; the check follows the dataclass field types,
so every section (and any section added later) is covered."""

from __future__ import annotations

import dataclasses
import typing

import pytest

from runtime import cli
from runtime.config import robot
from runtime.config.robot import load_robot_config
from runtime.errors import EXIT_ERROR, ConfigError

BAD = [
    ("camera = 5", "camera must be a [camera] table"),
    ("[extrinsic]\nxyz_m = \"abc\"", "[extrinsic] xyz_m must be a list of 3 numbers"),
    ("[extrinsic]\nxyz_m = [1, 2]", "[extrinsic] xyz_m must be a list of 3 numbers"),
    ("[extrinsic]\nrpy_rad = [0, \"a\", 0]", "[extrinsic] rpy_rad[1] must be a finite number"),
    ("[loop]\nmax_steps = 2.5", "[loop] max_steps must be a whole number"),
    ("[camera]\ncolor_width = true", "[camera] color_width must be a whole number"),
    ("[camera]\ncolor_width = 320.5", "[camera] color_width must be a whole number"),
    ("[camera]\nfps = inf", "[camera] fps must be a whole number"),
    ("[camera]\nframe_timeout_s = nan", "[camera] frame_timeout_s must be a finite number"),
    ("[camera]\nserial = 123", "[camera] serial must be a string"),
    ("[base]\nlimits = 3", "[base] limits must be a table"),
    ("[base]\nlimits = { max_linear_mps = 100 }", "max_linear_mps = 100 is outside"),
    ("[memory]\nmax_points = \"many\"", "[memory] max_points must be a whole number"),
    ("[safety]\nstop_distance_m = \"wide\"", "[safety] stop_distance_m must be a finite number"),
    ("[body]\nwidth_m = \"wide\"", "[body] width_m must be a finite number"),
    ("name = 3", "name must be a string"),
]


@pytest.mark.parametrize("text, needle", BAD)
def test_wrong_types_name_the_key(tmp_path, capsys, text, needle):
    path = tmp_path / "r.toml"
    path.write_text(text + "\n")
    with pytest.raises(ConfigError) as exc:
        load_robot_config(path)
    assert str(path) in str(exc.value) and needle in str(exc.value)
    assert cli.main(["run", "--build", str(tmp_path / "nobuild"), "--robot", str(path), "--source",
                     str(tmp_path)]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1
    assert path.read_text() == text + "\n"


def test_every_section_field_type_is_checked():
    """Each field of each section gets a value of a wrong type and is refused: new sections are covered too."""
    wrong = {int: "x", float: "x", str: 5, bool: "x", dict: 5}
    for section, cls in robot._SECTIONS.items():
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            hint = hints[f.name]
            base = next((a for a in typing.get_args(hint) if a is not type(None)), hint)
            base = typing.get_origin(base) or base
            value = [1, 2, 3] if base is not tuple and base not in wrong else wrong.get(base, "abc")
            with pytest.raises(ConfigError, match=rf"\[{section}\] {f.name}"):
                robot.robot_config_from_dict({section: {f.name: value}})


def test_shipped_robot_files_still_load():
    for path in robot.ROBOTS_DIR.glob("*.toml"):
        load_robot_config(path)
