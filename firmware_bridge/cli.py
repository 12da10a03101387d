"""`dynam3d base`: bring-up of a real base. `status` prints mode, e-stop, battery, errors and link health;
`forward METRES`, `turn DEGREES` run one closed-loop motion; `stop` sends zero and latches; `reset` clears the base's
error codes and re-enables command mode after checking that e-stop, bumpers and RC are clear. Motions use gentle
bring-up limits (`limits.gentle`: 0.2 m/s, 0.5 rad/s, 1 m or 90 degrees per command) unless `--full-speed`.
`--dry-run` prints the frames that would go on the wire without opening it; `--sim` runs against the simulated
firmware in this process. The runtime's wrapper (`runtime.commands.base`) adds `--robot R.toml` and passes that
file's limits in as `BaseLimits`; this module never reads robot files."""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from contextlib import ExitStack

from firmware_bridge.errors import BridgeConfigError
from firmware_bridge.factory import BACKENDS, DEFAULT_LIMITS, check_limits, open_base
from firmware_bridge.limits import BASE_LIMITS, BaseLimits, gentle, get_base_limits
from firmware_bridge.motion import nominal_duration_s

HELP = "bring-up of a base: status, forward, turn, stop, reset (gentle limits)"
ACTIONS = ("status", "forward", "turn", "stop", "reset")
log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=ACTIONS,
                        help="status | forward METRES | turn DEGREES (ccw +) | stop | reset")  # fmt: skip
    parser.add_argument("amount", nargs="?", type=float, default=None, help="metres for forward, degrees for turn")
    parser.add_argument("--backend", choices=BACKENDS, default=None, help="wire protocol (default agilex)")
    parser.add_argument("--channel", default=None, help="CAN channel (can0, an SLCAN tty) or serial port")
    parser.add_argument(
        "--interface", choices=("socketcan", "virtual", "slcan"), default=None,
        help="python-can interface for agilex (default socketcan)",
    )  # fmt: skip
    parser.add_argument("--limits", choices=sorted(BASE_LIMITS), default=None, help="named limits of the base")
    parser.add_argument("--full-speed", action="store_true",
                        help="use the limits as they are, not the gentle bring-up caps")  # fmt: skip
    parser.add_argument("--dry-run", action="store_true", help="print the frames that would be sent; open nothing")
    parser.add_argument("--sim", action="store_true", help="run against the simulated firmware in this process")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON line")


def _amount(args: argparse.Namespace) -> float:
    if args.action in ("forward", "turn"):
        if args.amount is None or not math.isfinite(args.amount):
            unit = "metres" if args.action == "forward" else "degrees"
            example = f"`base {args.action} 0.5`"
            raise BridgeConfigError(f"`base {args.action}` needs a finite amount in {unit}, e.g. {example}")
        return args.amount if args.action == "forward" else math.radians(args.amount)
    if args.amount is not None:
        raise BridgeConfigError(f"`base {args.action}` takes no amount")
    return 0.0


def resolve_limits(args: argparse.Namespace, limits: BaseLimits | None = None) -> BaseLimits:
    """`limits` (a robot file's, from the runtime) or `--limits NAME` or the backend's default, capped to the gentle
    bring-up limits unless `--full-speed`; validated for the backend's wire encoding."""
    if limits is not None and args.limits is not None:
        raise BridgeConfigError("give --robot or --limits, not both (the robot file names its limits)")
    chosen = limits if limits is not None else get_base_limits(args.limits or DEFAULT_LIMITS[args.backend])
    return check_limits(args.backend, chosen if args.full_speed else gentle(chosen))


def _dry_run(args: argparse.Namespace, amount: float, limits: BaseLimits) -> dict:
    frames: list[dict] = []
    out: dict = {"dry_run": True, "backend": args.backend, "action": args.action, "limits": limits.name}
    v = w = 0.0
    if args.action in ("forward", "turn"):
        from firmware_bridge.safety import SafetyLayer

        commanded, clipped = SafetyLayer(limits).clip_request(args.action, amount)
        vmax, amax = (
            (limits.max_linear_mps, limits.max_linear_accel_mps2)
            if args.action == "forward"
            else (limits.max_angular_radps, limits.max_angular_accel_radps2)
        )
        out.update(requested=amount, commanded=commanded, clipped=clipped,
                   nominal_duration_s=nominal_duration_s(commanded, vmax, amax), peak_speed=vmax)  # fmt: skip
        peak = math.copysign(vmax, commanded)
        v, w = (peak, 0.0) if args.action == "forward" else (0.0, peak)
    if args.backend == "agilex":
        from firmware_bridge.agilex import codec

        frames.append({"id": "0x421", "data": bytes(codec.control_mode_config(codec.MODE_CAN).data).hex()})
        if args.action != "status":
            msg = codec.motion_command(v, w)
            frames.append({"id": "0x111", "data": bytes(msg.data).hex(), "every_s": limits.control_period_s,
                           "note": "cruise command" if args.action != "stop" else "zero"})  # fmt: skip
    else:
        from firmware_bridge.kobuki import protocol as kp

        if args.action != "status":
            frames.append({"packet": kp.packet(kp.base_control(*kp.velocity_to_speed_radius(v, w))).hex()})
    out["frames"] = frames
    return out


def main(args: argparse.Namespace, limits: BaseLimits | None = None) -> int:
    """Run the action; `limits` (from a robot file) replaces `--limits`."""
    args.backend = args.backend or "agilex"
    amount = _amount(args)
    limits = resolve_limits(args, limits)
    if args.dry_run:
        result = _dry_run(args, amount, limits)
        print(json.dumps(result) if args.json else "\n".join(f"{k}: {v}" for k, v in result.items()))
        return 0
    channel, interface = args.channel, args.interface
    with ExitStack() as stack:
        if args.sim:
            if args.backend == "agilex":
                from firmware_bridge.sim.agilex import AgilexSimFirmware

                sim = stack.enter_context(AgilexSimFirmware(channel="dynam3d-cli-sim", interface="virtual"))
                channel, interface = sim.channel, "virtual"
            else:
                from firmware_bridge.sim.kobuki import KobukiSimFirmware

                channel = stack.enter_context(KobukiSimFirmware()).port
        if channel is None:
            raise BridgeConfigError("--channel is required (for example can0, /dev/ttyACM0 or /dev/ttyUSB0), or --sim")
        base = stack.enter_context(open_base(args.backend, channel=channel, interface=interface, limits=limits))
        if args.action == "status":
            import time

            time.sleep(3 * base.limits.control_period_s + 0.1)  # let feedback arrive
            status = base.status().as_dict()
            print(json.dumps(status, default=str) if args.json else "\n".join(f"{k}: {v}" for k, v in status.items()))
            if not status["link"]["up"]:
                _no_answer(args.backend, channel, interface, status["link"].get("frames_rx", 0))
                return 1
            return 0
        if args.action == "stop":
            base.stop()
            print(json.dumps({"stopped": True}) if args.json else "stopped (latched until reset)")
            return 0
        if args.action == "reset":
            base.reset()  # ResetRefused (a BridgeError) names what is still engaged
            status = base.status().as_dict()
            print(json.dumps({"reset": True, "status": status}, default=str) if args.json
                  else "reset: errors cleared, command mode enabled")  # fmt: skip
            return 0
        result = base.forward(amount) if args.action == "forward" else base.turn(amount)
        d = result.as_dict()
        print(json.dumps(d) if args.json else "\n".join(f"{k}: {v}" for k, v in d.items()))
        if not result.ok and d.get("reason") == "feedback_stale":
            _no_answer(args.backend, channel, interface, base.status().link.frames_rx)
        return 0 if result.ok else 1
    return 1


def _no_answer(backend: str, channel: str, interface: str | None, frames_rx: int) -> None:
    """The `dynam3d base: error:` line for a base that does not answer: which channel, and what to check."""
    if interface == "virtual":
        check = (f"nothing answers on the virtual bus {channel!r}: start the firmware (or a simulated one) on that "
                 f"channel in another process, or use --sim")
    elif backend == "kobuki":
        check = (f"check that the Kobuki is switched on, its USB cable is in, and {channel} is its port "
                 f"(`ls -l /dev/ttyUSB* /dev/kobuki`; you need to be in the dialout group)")
    else:
        check = (f"check that the base is switched on, in CAN command mode, its cable on {channel}, and the link up "
                 f"at the base's bitrate (`ip -details link show {channel}`: state UP, bitrate 500000)")
    what = "no feedback" if frames_rx == 0 else "feedback stopped"
    kind = interface or ("serial" if backend == "kobuki" else "socketcan")
    print(f"dynam3d base: error: {what} from the {backend} base on {kind} channel {channel}; "
          f"{check}", file=sys.stderr)


if __name__ == "__main__":  # `python -m firmware_bridge.cli forward 0.5 ...` without the runtime installed
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    p = argparse.ArgumentParser(prog="dynam3d base", description=HELP)
    add_arguments(p)
    try:
        sys.exit(main(p.parse_args()))
    except BridgeConfigError as exc:
        print(f"dynam3d base: error: {exc}", file=sys.stderr)
        sys.exit(2)
