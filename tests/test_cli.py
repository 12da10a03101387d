"""The `dynam3d` console script: every subcommand has a `--help`, and the README lists every subcommand and target."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from runtime.cli import SUBCOMMANDS, build_parser, nested_parsers
from tests.conftest import REPO


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "runtime.cli", *args], cwd=REPO, capture_output=True, text=True, timeout=300
    )


def test_top_level_help_lists_every_subcommand() -> None:
    out = _run("--help")
    assert out.returncode == 0, out.stderr
    for name in SUBCOMMANDS:
        assert name in out.stdout


@pytest.mark.parametrize("name", sorted(SUBCOMMANDS))
def test_subcommand_help(name: str) -> None:
    out = _run(name, "--help")
    assert out.returncode == 0, out.stderr
    assert f"dynam3d {name}" in out.stdout
    # a useful --help names at least one option beyond -h (a command with actions: each action's --help does)
    command = build_parser(name)._defaults["_command_parser"]
    nested = nested_parsers(command)
    helps = [q.format_help() for q in nested] if nested else [out.stdout]
    for text in helps:
        assert re.search(r"--(?!help)[a-z]", text), f"`dynam3d {name} --help` documents no option"


def test_readme_tables_cover_subcommands_and_make_targets() -> None:
    readme = (REPO / "README.md").read_text()
    for name in SUBCOMMANDS:
        assert f"`dynam3d {name}" in readme, f"README's command table lacks `dynam3d {name}`"
    targets = re.findall(r"^([a-z][a-z-]*):.*## ", (REPO / "Makefile").read_text(), flags=re.M)
    assert targets
    for target in targets:
        assert f"`make {target}`" in readme, f"README's Makefile table lacks `make {target}`"


def test_ci_runs_exactly_the_readme_test_commands() -> None:
    ci = (REPO / ".ci" / "run").read_text()
    commands = [line.strip() for line in ci.splitlines() if line.strip() and not line.startswith(("#", "set ", "cd "))]
    assert commands == ["make test"]
    readme = (REPO / "README.md").read_text()
    assert all(f"`{c}`" in readme or f"{c} " in readme for c in commands)
    # the robot install is proven by the same command: `make test` ends with the fresh-virtualenv check
    test_recipe = re.search(r"^test:.*\n((?:\t.*\n)+)", (REPO / "Makefile").read_text(), flags=re.M).group(1)
    assert "test-robot-install" in test_recipe
