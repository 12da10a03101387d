"""Zenoh sessions for `dynam3d serve` and `dynam3d run --remote`: which config, which endpoints, which keys.

Every session starts from a config file with multicast scouting and gossip off (configs/loopback.json5 unless
`--zenoh-config` names another, e.g. configs/lan.json5 with TLS), and talks only to the endpoints given on the
command line: the server listens on `--listen`, the robot connects to `--remote`. Keys: a robot asks
`dynam3d/robot/<robot_id>/step` (frames) and `dynam3d/robot/<robot_id>/hello` (the start-up handshake).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from runtime.errors import ConfigError

CONFIGS_DIR = Path(__file__).parent / "configs"
LOOPBACK_CONFIG = CONFIGS_DIR / "loopback.json5"
KEY_PREFIX = "dynam3d/robot"
_ENDPOINT = re.compile(r"^(tcp|tls|quic|udp)/(\[[0-9a-fA-F:]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")
_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def check_endpoint(spec: str, option: str) -> str:
    """`tcp/HOST:PORT` (or tls/quic/udp) as given, else a `ConfigError` naming the option."""
    if not isinstance(spec, str) or not _ENDPOINT.match(spec) or not 0 < int(spec.rsplit(":", 1)[1]) < 65536:
        raise ConfigError(f"{option} {spec!r} is not a Zenoh endpoint; write it as tcp/HOST:PORT, "
                          "e.g. tcp/127.0.0.1:7447 (tls/HOST:PORT with a TLS --zenoh-config)")
    return spec


def check_id(value: str, what: str) -> str:
    """A robot or server id: letters, digits, '-' and '_' (it becomes part of a Zenoh key)."""
    if not isinstance(value, str) or not _ID.match(value):
        raise ConfigError(f"{what} {value!r} must be 1-64 letters, digits, '-' or '_' (it names a Zenoh key)")
    return value


def step_key(robot_id: str) -> str:
    return f"{KEY_PREFIX}/{robot_id}/step"


def hello_key(robot_id: str) -> str:
    return f"{KEY_PREFIX}/{robot_id}/hello"


def _zenoh() -> Any:
    try:
        import zenoh
    except ModuleNotFoundError:
        raise ConfigError("the robot/workstation split needs Zenoh: pip install 'dynam3d-edge[remote]' "
                          "(eclipse-zenoh) on both machines") from None
    return zenoh


def make_config(listen: list[str] | None = None, connect: list[str] | None = None,
                config_file: str | Path | None = None) -> Any:
    """A `zenoh.Config` from `config_file` (default: the loopback one) with these endpoints filled in."""
    zenoh = _zenoh()

    path = Path(config_file) if config_file else LOOPBACK_CONFIG
    if not path.is_file():
        raise ConfigError(f"--zenoh-config {path} not found; see runtime/remote/configs/lan.json5 for an example")
    try:
        config = zenoh.Config.from_file(str(path))
        if listen is not None:
            config.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if connect is not None:
            config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    except zenoh.ZError as exc:
        raise ConfigError(f"zenoh config {path}: {str(exc).split(' at /')[0]}") from None
    return config


def scouting_off(config: Any) -> bool:
    """True when the config announces nothing on the network: multicast scouting and gossip both disabled."""
    return (json.loads(config.get_json("scouting/multicast/enabled")) is False
            and json.loads(config.get_json("scouting/gossip/enabled")) is False)


def endpoints_of(config: Any) -> list[str]:
    """The listen and connect endpoints a config names."""
    out: list[str] = []
    for key in ("listen/endpoints", "connect/endpoints"):
        value = json.loads(config.get_json(key))
        if isinstance(value, dict):  # per-mode form {router: [...], peer: [...]}
            value = [e for v in value.values() for e in v]
        out += list(value)
    return out


def is_loopback_only(config: Any) -> bool:
    """Scouting off and every endpoint on 127.0.0.1: the only configs tests, benchmarks and the demo may open."""
    endpoints = endpoints_of(config)
    return scouting_off(config) and bool(endpoints) and all(
        re.match(r"^tcp/127\.0\.0\.1:\d+$", e) for e in endpoints)


def open_session(config: Any) -> Any:
    """Open a Zenoh session (a `ConfigError` when the endpoint cannot be bound or parsed)."""
    zenoh = _zenoh()

    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise ConfigError(f"cannot open the Zenoh session ({str(exc).split(' at /')[0]}); is the port in use "
                          "or the address not on this machine?") from None


def describe(config: Any) -> str:
    """One log line saying what a session will announce and where it talks (tests read it from both processes)."""
    on_off = {True: "on", False: "off"}
    multicast = json.loads(config.get_json("scouting/multicast/enabled"))
    gossip = json.loads(config.get_json("scouting/gossip/enabled"))
    return (f"zenoh session: mode {json.loads(config.get_json('mode'))}, multicast scouting "
            f"{on_off.get(multicast, multicast)}, gossip {on_off.get(gossip, gossip)}, endpoints "
            f"{' '.join(endpoints_of(config))}, loopback only: {'yes' if is_loopback_only(config) else 'no'}")
