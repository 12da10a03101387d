"""Two-process helpers for the remote tests: a `dynam3d serve` process and robot files, on 127.0.0.1 only."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from tests.conftest import DATA, REPO

STATIC = str(DATA / "static")


def free_port() -> int:
    """A TCP port free on the loopback interface."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def robot_file(tmp_path: Path, name: str, **remote: object) -> Path:
    """A robot TOML for the sim base with a `[remote]` section (values as TOML literals)."""
    lines = [f'name = "{name}"', "[base]", 'backend = "agilex"', 'interface = "virtual"',
             f'channel = "remote-test-{name}"', 'limits_preset = "scout_mini"', "[remote]"]
    lines += [f"{k} = {json.dumps(v)}" for k, v in remote.items()]
    path = tmp_path / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


class ServeProcess:
    """`dynam3d serve` in its own process; its merged output is collected line by line."""

    def __init__(self, build: Path, port: int, memory_dir: Path, robots: str = "r1", *extra: str) -> None:
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "runtime.cli", "serve", "--build", str(build), "--listen", self.endpoint,
             "--robots", robots, "--memory-dir", str(memory_dir), *extra],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )
        self.lines: list[str] = []
        self._ready = threading.Event()
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)
            if line.startswith("serving as"):
                self._ready.set()
        self._ready.set()

    def wait_ready(self, timeout_s: float = 300) -> ServeProcess:
        assert self._ready.wait(timeout_s), "dynam3d serve did not start:\n" + self.log
        assert self.proc.poll() is None, "dynam3d serve exited:\n" + self.log
        return self

    @property
    def log(self) -> str:
        return "".join(self.lines)

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.proc.wait(60)
        time.sleep(0.2)  # let the pump read the last lines
        return int(self.proc.returncode)

    def __enter__(self) -> ServeProcess:
        return self.wait_ready()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def robot_cmd(endpoint: str, robot: Path, runs: Path, *extra: str, steps: int = 3,
              source: str = STATIC) -> list[str]:
    """`dynam3d profile --remote` for `steps` timed steps (the loop goes on whatever the policy decides)."""
    dry = ["--dry-run"] if source != "sim" else []
    return [sys.executable, "-m", "runtime.cli", "profile", "--remote", endpoint, "--robot", str(robot),
            "--source", source, "--steps", str(steps), "--runs-dir", str(runs), *dry, *extra]


def run_robot(*args: str, timeout: float = 600, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(robot_cmd(*args, **kw), cwd=REPO, capture_output=True, text=True, timeout=timeout)


def the_run(runs: Path) -> tuple[Path, dict]:
    """The single run folder under `runs` and its summary."""
    (run,) = list(Path(runs).iterdir())
    return run, json.loads((run / "summary.json").read_text())
