"""Every `--help` says what the command does: each option's default is shown, every number has its unit, the exit
codes are in the epilog; and numbers out of range are usage errors (exit 2) naming the option."""

from __future__ import annotations

import argparse
import re

import pytest

from runtime.cli import SUBCOMMANDS, build_parser, nested_parsers
from tests.test_loop_cli import _cli

# a unit, or a word that makes a plain count or an identifier of the number self-explanatory
UNIT = re.compile(r"((?<![\w'])(m|s|ms|px|pixels?|Hz|metres?|seconds?|degrees|deg|rad|frames?|steps?|points?|"
                  r"bytes|MB|GB|KiB|MiB|dimensionless|cases|episodes|runs|seed|share|fraction|quality|N-th|count|times|x)\b|%|/s\b|_m\b|_s\b)")


def _parsers() -> list[tuple[str, argparse.ArgumentParser]]:
    out = []
    for name in SUBCOMMANDS:
        command = build_parser(name)._defaults["_command_parser"]
        out.append((name, command))
        out += [(f"{name} {q.prog.split()[-1]}", q) for q in nested_parsers(command)]
    return out


PARSERS = _parsers()


def _is_number(action: argparse.Action) -> bool:
    t = action.type
    return t in (int, float) or getattr(t, "__name__", "") in ("number",) or getattr(t, "__name__", "").startswith(
        "int>=")


@pytest.mark.parametrize("name,parser", PARSERS, ids=[n for n, _ in PARSERS])
def test_help_shows_defaults_units_and_exit_codes(name, parser) -> None:
    text = parser.format_help()
    assert "exit codes:" in text and "2  usage error" in text, f"`dynam3d {name} --help` lacks the exit codes"
    for action in parser._actions:
        if action.help == argparse.SUPPRESS or isinstance(action, argparse._SubParsersAction):
            continue
        flag = "/".join(action.option_strings) or action.dest
        shown = parser.formatter_class(prog="x")._get_help_string(action) or ""
        silent = action.default is None or action.default is False or action.default == argparse.SUPPRESS
        if action.option_strings and not silent and action.nargs != 0:
            assert "default" in shown.lower(), f"dynam3d {name} {flag}: default {action.default!r} not shown"
        if _is_number(action):
            assert UNIT.search(f"{shown} {action.dest}"), f"dynam3d {name} {flag}: a number without a unit: {shown!r}"


@pytest.mark.parametrize("argv,flag", [
    (["run", "--source", "sim", "--max-steps", "0"], "--max-steps"),
    (["profile", "--source", "sim", "--steps", "-3"], "--steps"),
    (["record", "--out", "x.mcap", "--frames", "0"], "--frames"),
    (["record", "--out", "x.mcap", "--timeout-s", "inf"], "--timeout-s"),
    (["memory", "eval", "rec", "--memory", "m.d3m", "--stride", "0"], "--stride"),
    (["memory", "eval", "rec", "--memory", "m.d3m", "--max-frames", "-1"], "--max-frames"),
    (["replay", "rec", "--min-valid-depth", "2"], "--min-valid-depth"),
    (["verify", "build/x", "--max-abs-err", "-1"], "--max-abs-err"),
    (["verify", "build/x", "--min-cosine", "1.5"], "--min-cosine"),
])
def test_out_of_range_numbers_are_usage_errors(argv, flag, tmp_path) -> None:
    out = _cli(*argv, timeout=60)
    assert out.returncode == 2, out.stderr
    assert flag in out.stderr and "Traceback" not in out.stderr


def test_version_and_profile_flag_conflicts() -> None:
    out = _cli("--version", timeout=60)
    assert out.returncode == 0 and out.stdout.startswith("dynam3d-edge ")
    out = _cli("profile", "--build", "build/test-cache/tiny-fp32", "--source", "sim", "--max-steps", "5", timeout=60)
    assert out.returncode == 2 and "--steps" in out.stderr
    out = _cli("profile", "--build", "build/test-cache/tiny-fp32", "--source", "sim", "--dry-run", "--move",
               timeout=60)
    assert out.returncode == 2 and "--move" in out.stderr
