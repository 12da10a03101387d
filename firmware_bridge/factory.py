"""`open_base`: one constructor for every backend, so the runtime and the CLI never name backend classes."""

from __future__ import annotations

from firmware_bridge.base import MotionBase
from firmware_bridge.errors import BridgeConfigError
from firmware_bridge.limits import BaseLimits, get_base_limits

BACKENDS = ("agilex", "kobuki")
DEFAULT_LIMITS = {"agilex": "scout_mini", "kobuki": "kobuki"}


def check_limits(backend: str, limits: str | BaseLimits) -> BaseLimits:
    """The limits, validated for `backend`'s wire encoding too (AgileX: the 0x111 DBC ranges); raises
    BridgeConfigError naming the key. Opens nothing, so a robot file can be checked before anything moves."""
    resolved = get_base_limits(limits)
    if backend == "agilex":
        from firmware_bridge.agilex.backend import check_encodable

        check_encodable(resolved)
    return resolved


def open_base(
    backend: str = "agilex",
    channel: str | None = None,
    interface: str | None = None,
    limits: str | BaseLimits | None = None,
    start: bool = True,
) -> MotionBase:
    """Build (and by default start) a backend: `agilex` over CAN (`interface` socketcan|virtual|slcan, channel e.g.
    can0) or `kobuki` over serial (channel e.g. /dev/ttyUSB0). Use the result as a context manager."""
    if backend not in BACKENDS:
        raise BridgeConfigError(f"unknown base backend {backend!r}; choose one of {BACKENDS}")
    prof = check_limits(backend, limits if limits is not None else DEFAULT_LIMITS[backend])
    if backend == "agilex":
        from firmware_bridge.agilex.backend import AgilexV2Base

        base: MotionBase = AgilexV2Base(channel=channel or "can0", interface=interface or "socketcan", limits=prof)
    else:
        if interface not in (None, "serial"):
            raise BridgeConfigError(f"the kobuki backend talks serial; drop --interface {interface}")
        from firmware_bridge.kobuki.backend import KobukiBase

        base = KobukiBase(port=channel or "/dev/kobuki", limits=prof)
    return base.start() if start else base
