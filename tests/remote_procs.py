"""Two-process helpers for the remote tests: a `dynam3d serve` process and robot files, on 127.0.0.1 only."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tests.conftest import DATA, REPO
from tools.serve_process import ServeProcess, free_port

__all__ = ["ServeProcess", "free_port", "robot_cmd", "robot_file", "run_robot", "the_run"]

STATIC = str(DATA / "static")


def robot_file(tmp_path: Path, name: str, memory: dict | None = None, **remote: object) -> Path:
    """A robot TOML for the sim base with a `[remote]` section (values as TOML literals) and, given `memory`, a
    `[memory]` section."""
    lines = [f'name = "{name}"', "[base]", 'backend = "agilex"', 'interface = "virtual"',
             f'channel = "remote-test-{name}"', 'limits_preset = "scout_mini"',
             "[extrinsic]", "xyz_m = [0.0, 0.0, 1.25]", "rpy_rad = [0.0, 0.25, 0.0]"]  # the sim's pitched mount
    if memory:
        lines += ["[memory]", *(f"{k} = {json.dumps(v)}" for k, v in memory.items())]
    lines += ["[remote]"]
    lines += [f"{k} = {json.dumps(v)}" for k, v in remote.items()]
    path = tmp_path / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def robot_cmd(endpoint: str, robot: Path, runs: Path, *extra: str, steps: int = 3,
              source: str = STATIC) -> list[str]:
    """`dynam3d profile --remote` for `steps` timed steps (the loop goes on whatever the policy decides)."""
    dry = ["--dry-run"] if source != "sim" else ["--move"]  # `profile` opens the sim's base only with --move
    return [sys.executable, "-m", "runtime.cli", "profile", "--remote", endpoint, "--robot", str(robot),
            "--source", source, "--steps", str(steps), "--runs-dir", str(runs), *dry, *extra]


def run_robot(*args: str, timeout: float = 600, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(robot_cmd(*args, **kw), cwd=REPO, capture_output=True, text=True, timeout=timeout)


def the_run(runs: Path) -> tuple[Path, dict]:
    """The single run folder under `runs` and its summary."""
    (run,) = list(Path(runs).iterdir())
    return run, json.loads((run / "summary.json").read_text())
