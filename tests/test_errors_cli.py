"""The CLI's error funnel: user errors one line + exit 1, usage errors exit 2, bugs a traceback + exit 3, early
signals a clean exit 0."""

from __future__ import annotations

import errno
import os
import signal

import pytest

from runtime import cli
from runtime.errors import EXIT_BUG, EXIT_ERROR, EXIT_OK, EXIT_USAGE, RecordingError


def _patch_main(monkeypatch, command: str, fn) -> None:
    module = cli._load(command)
    monkeypatch.setattr(module, "main", fn)


def test_user_error_is_one_line_exit_1(capsys, tmp_path):
    rc = cli.main(["replay", str(tmp_path / "nope.mcap")])
    err = capsys.readouterr().err.strip()
    assert rc == EXIT_ERROR
    assert err.count("\n") == 0 and "nope.mcap" in err and "Traceback" not in err


@pytest.mark.parametrize("argv, option", [
    (["replay", "x.mcap", "--max-frames", "-1"], "--max-frames"),
    (["replay", "x.mcap", "--min-valid-depth", "nan"], "--min-valid-depth"),
    (["record", "--out", "x.mcap", "--seed", "-3"], "--seed"),
    (["record", "--out", "x.mcap", "--frames", "0"], "--frames"),
    (["explore", "rec", "--save", "m.d3m", "--stride", "0"], "--stride"),
    (["run", "--build", "b", "--max-steps", "-5"], "--max-steps"),
    (["run", "--build", "b", "--seed", "-1"], "--seed"),
    (["profile", "--build", "b", "--steps", "0"], "--steps"),
])
def test_numbers_out_of_range_are_usage_errors(capsys, argv, option):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == EXIT_USAGE
    assert option in err and "Traceback" not in err


def test_project_error_message_keeps_one_line(monkeypatch, capsys):
    def boom(args):
        raise RecordingError("a.mcap: damaged\n  at offset 12; re-record it")

    _patch_main(monkeypatch, "replay", boom)
    assert cli.main(["replay", "a.mcap"]) == EXIT_ERROR
    err = capsys.readouterr().err.strip()
    assert err == "dynam3d replay: error: a.mcap: damaged at offset 12; re-record it"


@pytest.mark.parametrize("code, fix", [(errno.ENOSPC, "disk is full"), (errno.EISDIR, "is a folder"),
                                       (errno.ENOTDIR, "not a folder"), (errno.EFBIG, "too large")])
def test_os_errors_on_a_path_name_the_file(monkeypatch, capsys, code, fix):
    def boom(args):
        raise OSError(code, os.strerror(code), "/data/map.d3m")

    _patch_main(monkeypatch, "replay", boom)
    assert cli.main(["replay", "a.mcap"]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert "/data/map.d3m" in err and fix in err and "Traceback" not in err


def test_a_bug_shows_traceback_and_where_to_report(monkeypatch, capsys):
    def boom(args):
        return {}["missing"]

    _patch_main(monkeypatch, "replay", boom)
    assert cli.main(["replay", "a.mcap"]) == EXIT_BUG
    err = capsys.readouterr().err
    assert "Traceback" in err and "KeyError" in err and "bug" in err and "report" in err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_before_the_command_installs_its_handler_is_a_clean_stop(monkeypatch, capsys, sig):
    before = signal.getsignal(sig)

    def killed_while_loading(args):
        os.kill(os.getpid(), sig)  # what a user does while the models load
        raise AssertionError("the signal should have stopped the command")

    _patch_main(monkeypatch, "replay", killed_while_loading)
    assert cli.main(["replay", "a.mcap"]) == EXIT_OK
    err = capsys.readouterr().err
    assert f"stopped by {sig.name}" in err and "Traceback" not in err
    assert signal.getsignal(sig) == before, "the CLI restores the handlers it installed"


def test_llm_layers_checked_before_export_starts(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["export", "--preset", "tiny", "--out", "build/never", "--llm-layers", "-1"])
    assert exc.value.code == EXIT_USAGE and "--llm-layers" in capsys.readouterr().err


@pytest.mark.parametrize("amount", ["-1e9", "-2.5E-1", "-inf"])
def test_negative_numbers_with_exponents_are_values_not_options(capsys, amount):
    rc = cli.main(["base", "forward", amount, "--dry-run"])
    err = capsys.readouterr().err
    assert "unrecognized arguments" not in err and "Traceback" not in err
    assert rc in (EXIT_OK, EXIT_ERROR)  # the bridge decides (clips, or refuses a non-finite amount in one line)
