"""`dynam3d base status|forward` on a virtual CAN bus where no firmware answers: the table, then one
`dynam3d base: error:` line naming the channel and what to check, exit 1 (python-can's real `virtual` bus)."""

from __future__ import annotations

import pytest

from runtime.cli import main as cli_main


@pytest.mark.parametrize("action", [["status"], ["forward", "0.1"]])
def test_a_base_that_does_not_answer_ends_with_an_error_line(action, capsys) -> None:
    channel = f"dynam3d-test-silent-{action[0]}"
    code = cli_main(["base", *action, "--backend", "agilex", "--interface", "virtual", "--channel", channel])
    err = capsys.readouterr().err
    assert code == 1
    lines = [x for x in err.splitlines() if x.startswith("dynam3d base: error:")]
    assert len(lines) == 1, err
    assert f"virtual channel {channel}" in lines[0] and "no feedback" in lines[0]
    assert "start the firmware" in lines[0] and "--sim" in lines[0]


def test_a_base_that_answers_prints_no_error_line(capsys) -> None:
    assert cli_main(["base", "status", "--backend", "agilex", "--sim"]) == 0
    assert "error:" not in capsys.readouterr().err
