"""`dynam3d`: one console script, one subcommand per job. Subcommand modules are imported only when chosen.

Each subcommand module defines `HELP` (one line), `add_arguments(parser)` and `main(args) -> int`. The table below is
the only place a subcommand is registered; `dynam3d export` lives in `export/` and is loaded lazily, so importing the
runtime (or running `dynam3d run`) never loads torch.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import re
import signal
import sys
import threading
import traceback
from collections.abc import Sequence

from runtime.errors import EXIT_BUG, EXIT_ERROR, EXIT_OK, EXIT_USAGE, UsageError
from runtime.logs import configure_logging
from runtime.user_errors import REPORT_BUGS_AT, user_message

# name -> (module, one-line help). Keep in step with the README's command table (a test checks it).
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("runtime.commands.demo", "the embedded default: closed-loop episode in the sim on the demo build"),
    "run": ("runtime.commands.run", "navigate: live D435i, a recording or the sim, base over CAN or serial"),
    "serve": ("runtime.commands.serve", "serve decisions to robots over Zenoh: perception, memory and policy on the "
                                        "workstation's GPU"),
    "profile": ("runtime.commands.profile", "run the loop N steps and print per-stage latency, trace and chart"),
    "record": ("runtime.commands.record", "record frames and poses from a source into an MCAP file"),
    "replay": ("runtime.commands.replay", "play a recording back through the frame pipeline and print each frame"),
    "export-tum": ("runtime.commands.export_tum", "convert an MCAP recording into a TUM RGB-D fixture folder"),
    "explore": ("runtime.commands.explore", "build a 3D memory from a scan recording and save it (.d3m)"),
    "calibration": ("runtime.commands.calibration", "write a TUM folder's calibration.json from fx fy cx cy, "
                    "resolution and depth scale"),
    "memory": ("runtime.commands.memory", "inspect a saved memory: counts, bounds, top-down PNG"),
    "export": ("export.cli", "export checkpoints into a verified ONNX build (needs the [export] extra)"),
    "verify": ("runtime.commands.verify", "check a build's hashes and signatures and print its parity table"),
    "robot": ("runtime.commands.robot", "check a robot file: every key resolved, the camera's blind zone, base "
                                        "limits, body and safety zones"),
    "doctor": ("runtime.commands.doctor", "check this machine for a robot: camera on USB3, udev, CAN or serial, "
                                          "onnxruntime providers, build, versions"),
    "base": ("runtime.commands.base", "bring-up of a base: status, forward, turn, stop, reset (gentle limits)"),
}

log = logging.getLogger("dynam3d")
# argparse's own pattern misses exponents (-1e9) and `inf`; such a value is a (possibly out-of-range) number
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)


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


EXIT_CODES_EPILOG = ("exit codes:\n"
                     "  0  done (also a clean stop by Ctrl-C or SIGTERM)\n"
                     "  1  a user error or a failed check: one line naming the file, key or flag and the fix\n"
                     "  2  usage error: the command line itself is wrong\n"
                     "  3  internal error: a bug in dynam3d (traceback, and where to report it)")


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Every option's default in its help (except flags and "none" defaults, whose help says what happens), and
    examples and exit codes in the epilog kept as written."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.default is None or action.default is False or action.default == argparse.SUPPRESS \
                or "default" in text.lower():
            return text
        return super()._get_help_string(action)


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("dynam3d-edge")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def nested_parsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """The parsers of a command's own subcommands (`memory inspect`, `robot check`)."""
    return [q for a in parser._actions if isinstance(a, argparse._SubParsersAction) for q in a.choices.values()]


def build_parser(chosen: str | None) -> argparse.ArgumentParser:
    """The top-level parser; only the chosen subcommand's module is imported to add its arguments."""
    parser = argparse.ArgumentParser(
        prog="dynam3d",
        description="Dynam3D on a robot: export models to ONNX, run navigation, record, replay and profile.",
        epilog=EXIT_CODES_EPILOG, formatter_class=HelpFormatter,
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("--version", action="version", version=f"dynam3d-edge {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text, formatter_class=HelpFormatter)
        p._negative_number_matcher = _NEGATIVE_NUMBER  # `base forward -1e9` is a number, not an option
        if name == chosen:
            _load(name).add_arguments(p)
            for q in (p, *nested_parsers(p)):
                q.formatter_class = HelpFormatter  # a command's own choice of formatter would drop the defaults
                q.epilog = f"{q.epilog}\n\n{EXIT_CODES_EPILOG}" if q.epilog else EXIT_CODES_EPILOG
            parser.set_defaults(_command_parser=p)
    return parser


class _StopSignal(KeyboardInterrupt):
    """SIGINT or SIGTERM before the command installed its own handler (e.g. while the models load)."""


def _early_stop(signum: int, frame: object) -> None:
    signal.signal(signum, signal.SIG_DFL)  # a second signal is not caught again
    raise _StopSignal(signal.Signals(signum).name)


def _install_early_stop() -> dict[int, object]:
    """SIGINT/SIGTERM become a clean stop from the first instant; the loop replaces these with its own handlers."""
    previous: dict[int, object] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, _early_stop)
    return previous


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `dynam3d` console script; the one place where errors become messages and exit codes.

    Exit codes (runtime.errors): 0 done or stopped by a signal, 1 user error (one line naming the thing and the fix),
    2 usage error (argparse's usage line), 3 a bug (traceback and where to report it).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    previous = _install_early_stop()
    try:
        return _main(argv)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]


def _main(argv: list[str]) -> int:
    chosen = next((a for a in argv if a in SUBCOMMANDS), None)
    name = chosen or "dynam3d"
    args = None
    try:
        parser = build_parser(chosen)
        args = parser.parse_args(argv)  # usage errors exit EXIT_USAGE (2) with argparse's usage line
        configure_logging(verbose=args.verbose)
        if not args.command:
            parser.print_help()
            return EXIT_USAGE
        return int(_load(args.command).main(args) or 0)
    except _StopSignal as exc:
        print(f"dynam3d {name}: stopped by {exc} before the command started its work; nothing was saved",
              file=sys.stderr)
        return EXIT_OK
    except KeyboardInterrupt:
        print(f"dynam3d {name}: interrupted", file=sys.stderr)
        return EXIT_OK
    except SystemExit:
        raise
    except UsageError as exc:  # a combination argparse cannot express, found by the command: exit 2 as argparse does
        command_parser = getattr(args, "_command_parser", None)
        if command_parser is not None:
            command_parser.print_usage(sys.stderr)
        print(f"dynam3d {name}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:
        message = user_message(exc)
        verbose = "-v" in argv or "--verbose" in argv
        if message is not None:
            if verbose:
                traceback.print_exc()
            print(f"dynam3d {name}: error: {message}", file=sys.stderr)
            return EXIT_ERROR
        traceback.print_exc()
        print(f"dynam3d {name}: internal error ({type(exc).__name__}): this is a bug in dynam3d, not in your input; "
              f"please report it at {REPORT_BUGS_AT}", file=sys.stderr)
        return EXIT_BUG


if __name__ == "__main__":
    sys.exit(main())
