"""`dynam3d`: one console script, one subcommand per job. Subcommand modules are imported only when chosen.

Each subcommand module defines `HELP` (one line), `add_arguments(parser)` and `main(args) -> int`. The table below is
the only place a subcommand is registered; `dynam3d export` lives in `export/` and is loaded lazily, so importing the
runtime (or running `dynam3d run`) never loads torch.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from runtime.logs import configure_logging

# name -> (module, one-line help). Keep in step with the README's command table (a test checks it).
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("runtime.commands.demo", "the embedded default: closed-loop episode in the sim on the demo build"),
    "run": ("runtime.commands.run", "navigate: live D435i, a recording or the sim, base over CAN or serial"),
    "profile": ("runtime.commands.profile", "run the loop N steps and print per-stage latency, trace and chart"),
    "record": ("runtime.commands.record", "record frames and poses from a source into an MCAP file"),
    "replay": ("runtime.commands.replay", "play a recording back through the frame pipeline and print each frame"),
    "export-tum": ("runtime.commands.export_tum", "convert an MCAP recording into a TUM RGB-D fixture folder"),
    "explore": ("runtime.commands.explore", "build a 3D memory from a scan recording and save it (.d3m)"),
    "memory": ("runtime.commands.memory", "inspect a saved memory: counts, bounds, top-down PNG"),
    "export": ("export.cli", "export checkpoints into a verified ONNX build (needs the [export] extra)"),
    "verify": ("runtime.commands.verify", "check a build's hashes and signatures and print its parity table"),
    "base": ("firmware_bridge.cli", "bring-up of a real base: status, forward, turn, stop (with --dry-run)"),
}

log = logging.getLogger("dynam3d")


def _load(name: str):
    module_name, _ = SUBCOMMANDS[name]
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and module_name.startswith(exc.name):
            raise SystemExit(f"dynam3d {name}: not available in this version ({module_name} is missing)") from exc
        if exc.name == "onnxruntime":  # the runtime depends on neither ORT wheel: the install picks exactly one
            raise SystemExit(f"dynam3d {name}: onnxruntime is not installed; install exactly one of "
                             "`pip install 'dynam3d-edge[cpu]'` or `pip install 'dynam3d-edge[gpu]'`") from exc
        raise SystemExit(
            f"dynam3d {name}: needs the Python package '{exc.name}', which is not installed; "
            f"install the matching extra (for example `pip install 'dynam3d-edge[export]'`)"
        ) from exc


def build_parser(chosen: str | None) -> argparse.ArgumentParser:
    """The top-level parser; only the chosen subcommand's module is imported to add its arguments."""
    parser = argparse.ArgumentParser(
        prog="dynam3d",
        description="Dynam3D on a robot: export models to ONNX, run navigation, record, replay and profile.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            _load(name).add_arguments(p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `dynam3d` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    chosen = next((a for a in argv if a in SUBCOMMANDS), None)
    parser = build_parser(chosen)
    args = parser.parse_args(argv)
    configure_logging(verbose=args.verbose)
    if not args.command:
        parser.print_help()
        return 2
    try:
        return int(_load(args.command).main(args) or 0)
    except KeyboardInterrupt:
        log.warning("interrupted")
        return 130
    except Exception as exc:  # user-facing project errors: one line, no traceback
        if getattr(exc, "user_facing", False) and not args.verbose:
            print(f"dynam3d {args.command}: error: {exc}", file=sys.stderr)
            return 1
        raise


if __name__ == "__main__":
    sys.exit(main())
