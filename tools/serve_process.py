"""`dynam3d serve` as a child process on 127.0.0.1, for the remote tests, `bench-offload` and `make demo-remote`."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    """A TCP port free on the loopback interface."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServeProcess:
    """`dynam3d serve` in its own process listening on 127.0.0.1:`port`; its merged output is kept line by line."""

    def __init__(self, build: Path, port: int, memory_dir: Path, robots: str = "r1", *extra: str,
                 scheme: str = "tcp", cores: set[int] | None = None) -> None:
        """`cores`: run the server on these cores from its start, so its onnxruntime sessions size their thread
        pools to them (pinning a running server leaves pools sized for every core, spinning on fewer)."""
        self.endpoint = f"{scheme}/127.0.0.1:{port}"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "runtime.cli", "serve", "--build", str(build), "--listen", self.endpoint,
             "--robots", robots, "--memory-dir", str(memory_dir), *extra],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            preexec_fn=(lambda: os.sched_setaffinity(0, cores)) if cores else None,
        )
        self.lines: list[str] = []
        self.ready_wall_s: float | None = None  # wall clock when "serving as" was printed
        self._ready = threading.Event()
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)
            if line.startswith("serving as"):
                self.ready_wall_s = time.time()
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
