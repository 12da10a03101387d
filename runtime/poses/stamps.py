"""Frame stamps as integer nanoseconds in files, so a stamp written as text or as a ROS Time reads back identically."""

from __future__ import annotations

from decimal import Decimal, InvalidOperation


def to_ns(stamp_s: float) -> int:
    """Nanoseconds of a stamp in seconds (rounded)."""
    return int(round(float(stamp_s) * 1e9))


def from_ns(ns: int) -> float:
    """Seconds of a nanosecond stamp; every reader converts through here."""
    return ns / 1e9


def ns_to_text(ns: int) -> str:
    """`sec.nanosec` with 9 decimals, exact (TUM tools read it as a float)."""
    sign = "-" if ns < 0 else ""
    ns = abs(ns)
    return f"{sign}{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"


def text_to_ns(text: str) -> int:
    """Nanoseconds of a decimal stamp text (exact for up to 9 decimals); raises ValueError on junk."""
    try:
        value = Decimal(text)
    except InvalidOperation as exc:
        raise ValueError(f"not a timestamp: {text!r}") from exc
    if not value.is_finite():
        raise ValueError(f"the timestamp {text!r} is not finite")
    ns = int((value * 1_000_000_000).to_integral_value())
    if abs(ns) >= 2**63:
        raise ValueError(f"the timestamp {text!r} is out of range (more than 292 years from 1970)")
    return ns
