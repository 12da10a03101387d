"""`--viz web[:PORT]`: rerun's web viewer and its data stream, for a browser on a laptop beside the robot.

rerun's own CLI (shipped in the rerun-sdk wheel, the web viewer's wasm inside it: works offline) runs as a child
process: it serves the viewer over HTTP on PORT and a gRPC proxy on PORT+1, both bound to `--viz-bind` (127.0.0.1
unless told otherwise). The robot's process only streams to that proxy as a client, so a browser connecting,
reloading or leaving talks to the child, never to the loop; the proxy keeps the stream in memory (bounded) so a late
viewer sees the run from its start.
"""

from __future__ import annotations

import argparse
import logging
import os
import socket
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

from runtime.errors import ConfigError

log = logging.getLogger(__name__)
DEFAULT_WEB_PORT = 9090
LOOPBACK = "127.0.0.1"
SERVER_MEMORY_LIMIT = "512MiB"  # what the proxy keeps for late viewers; the oldest steps go first


def viz_mode(value: str) -> str:
    """argparse type of `--viz`: save, connect, web or web:PORT (PORT 1..65534: the stream takes PORT+1)."""
    if value in ("save", "connect", "web"):
        return value
    if value.startswith("web:"):
        port = value[4:]
        if port.isdigit() and 1 <= int(port) <= 65534:
            return value
        raise argparse.ArgumentTypeError(f"web port must be 1..65534 (the stream uses PORT+1), got {port!r}; "
                                         "e.g. --viz web:9090")
    raise argparse.ArgumentTypeError(f"{value!r} is not a view: use save, connect, web or web:PORT")


def web_port_of(mode: str | None) -> int | None:
    """The web viewer's port of a `--viz` value, None when it is not a web view."""
    if mode == "web":
        return DEFAULT_WEB_PORT
    if mode and mode.startswith("web:"):
        return int(mode[4:])
    return None


@dataclass(frozen=True)
class WebSpec:
    """Where the viewer listens: HTTP on `web_port`, the gRPC stream on `web_port + 1`, both on `bind`."""

    web_port: int = DEFAULT_WEB_PORT
    bind: str = LOOPBACK

    def __post_init__(self) -> None:
        if not 1 <= self.web_port <= 65534:
            raise ConfigError(f"web viewer port must be 1..65534, got {self.web_port}")
        try:
            socket.getaddrinfo(self.bind, None, 0, socket.SOCK_STREAM, 0, socket.AI_NUMERICHOST)
        except socket.gaierror:
            raise ConfigError(f"--viz-bind {self.bind!r} is not an IP address; give one, e.g. 127.0.0.1 or "
                              "0.0.0.0") from None

    @property
    def grpc_port(self) -> int:
        return self.web_port + 1

    @property
    def host(self) -> str:
        """The address a browser uses: the bind address, or this machine's name when bound to every interface."""
        return socket.gethostname() if self.bind in ("0.0.0.0", "::") else self.bind  # noqa: S104

    @property
    def is_loopback(self) -> bool:
        return self.bind.startswith("127.") or self.bind == "::1"


def web_spec(args: argparse.Namespace) -> WebSpec | None:
    """The `WebSpec` of `--viz web[:PORT]` and `--viz-bind`; None for another view (or none)."""
    port = web_port_of(getattr(args, "viz", None))
    if port is None:
        if getattr(args, "viz_bind", LOOPBACK) != LOOPBACK or getattr(args, "viz_hold", False):
            raise ConfigError("--viz-bind and --viz-hold need --viz web[:PORT]; add it, or drop them")
        return None
    return WebSpec(web_port=port, bind=args.viz_bind)


def rerun_executable() -> Path:
    """The rerun CLI inside the installed rerun-sdk wheel."""
    try:
        import rerun_cli
    except ModuleNotFoundError:
        raise ConfigError("--viz web needs rerun: pip install 'dynam3d-edge[viz]' (rerun-sdk)") from None
    exe = Path(rerun_cli.__file__).parent / "rerun"
    if not exe.is_file():
        raise ConfigError(f"rerun's CLI is missing from {exe.parent}; reinstall rerun-sdk (pip install "
                          "'dynam3d-edge[viz]')")
    return exe


def _idle_priority(pid: int) -> None:
    """Put the viewer's process on otherwise idle CPU only (Linux SCHED_IDLE): serving a browser never takes CPU
    from the loop. A separate process, so no lock is shared with the loop (a thread at idle priority could sit on
    the interpreter lock)."""
    try:
        os.sched_setscheduler(pid, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError) as exc:
        log.debug("viz: the viewer runs at normal priority (%s)", exc)


def _listening(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


def _free(bind: str, port: int) -> bool:
    family = socket.AF_INET6 if ":" in bind else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        try:
            s.bind((bind, port))
        except OSError:
            return False
    return True


class WebViewer:
    """The child process serving the web viewer and the gRPC stream; `grpc_url` is where the SDK logs to."""

    def __init__(self, spec: WebSpec, start_timeout_s: float = 30.0) -> None:
        self.spec = spec
        for port, what in ((spec.web_port, "web viewer"), (spec.grpc_port, "data stream")):
            if not _free(spec.bind, port):
                raise ConfigError(f"port {port} on {spec.bind} (the {what}) is in use; pick another with "
                                  f"--viz web:PORT (the stream takes PORT+1)")
        if not spec.is_loopback:
            log.warning("viz: the web view listens on %s with NO authentication: anyone who can reach this machine "
                        "sees the camera and the map; bind 127.0.0.1 (the default) and use an SSH tunnel where "
                        "that matters", spec.bind)
        cmd = [str(rerun_executable()), "--serve-web", "--bind", spec.bind, "--port", str(spec.grpc_port),
               "--web-viewer-port", str(spec.web_port), "--hide-welcome-screen",
               "--server-memory-limit", SERVER_MEMORY_LIMIT]
        if not spec.is_loopback:  # the page comes from this host's name or address, not localhost
            cmd += ["--cors-allow-origin", f"http://*:{spec.web_port}"]
        env = dict(os.environ, RERUN_APP_ONLY="true")  # as rerun's own spawn does: no analytics opt-in prompt
        self.proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL, start_new_session=True)  # a Ctrl-C is ours to handle
        _idle_priority(self.proc.pid)
        probe = LOOPBACK if spec.bind in ("0.0.0.0", LOOPBACK) else ("::1" if spec.bind == "::" else spec.bind)  # noqa: S104
        deadline = time.monotonic() + start_timeout_s
        while not (_listening(probe, spec.web_port) and _listening(probe, spec.grpc_port)):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.close()
                raise ConfigError(f"rerun's web viewer did not start on {spec.bind}:{spec.web_port} (exit "
                                  f"{self.proc.returncode}); check the ports are free and rerun-sdk is installed")
            time.sleep(0.05)

    @property
    def grpc_url(self) -> str:
        return f"rerun+http://{LOOPBACK if self.spec.is_loopback else self.spec.host}:{self.spec.grpc_port}/proxy"

    @property
    def url(self) -> str:
        """The page to open: the viewer, told where its stream is."""
        stream = f"rerun+http://{self.spec.host}:{self.spec.grpc_port}/proxy"
        return f"http://{self.spec.host}:{self.spec.web_port}/?url={quote(stream, safe='')}"

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
