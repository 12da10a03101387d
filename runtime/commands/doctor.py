"""`dynam3d doctor`: check this machine for a robot run, one line per check (ok, or what to do); exit 1 on a failure."""

from __future__ import annotations

import argparse

from runtime.errors import EXIT_ERROR, EXIT_OK

HELP = "check this machine for a robot: camera on USB3, udev, CAN or serial, onnxruntime providers, build, versions"
PROVIDER_NAMES = {"cpu": "CPUExecutionProvider", "cuda": "CUDAExecutionProvider",
                  "tensorrt": "TensorrtExecutionProvider"}
CHECKS = ("python", "packages", "providers", "camera", "udev", "base", "build")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robot", default=None,
                        help="robot TOML (or a shipped name): its [base] link is checked (CAN interface up at 500 "
                             "kbit/s, or the serial port and its permissions); without it the base is not checked")
    parser.add_argument("--build", default=None, help="also verify this build's hashes and signatures")
    parser.add_argument("--providers", default="cpu",
                        help="onnxruntime providers that must load and run a session, comma separated: cpu, cuda, "
                             "tensorrt")
    parser.add_argument("--only", default=",".join(CHECKS),
                        help=f"comma-separated subset of the checks: {', '.join(CHECKS)}")


def main(args: argparse.Namespace) -> int:
    from runtime.doctor import checks as c
    from runtime.errors import UsageError

    only = [x.strip() for x in args.only.split(",") if x.strip()]
    unknown = sorted(set(only) - set(CHECKS))
    if unknown:
        raise UsageError(f"--only: unknown check(s) {unknown}; choose from {', '.join(CHECKS)}")
    wanted = []
    for p in (x.strip() for x in args.providers.split(",") if x.strip()):
        if p not in PROVIDER_NAMES:
            raise UsageError(f"--providers: unknown provider {p!r}; choose from {', '.join(PROVIDER_NAMES)}")
        wanted.append(PROVIDER_NAMES[p])
    lines: list[c.Check] = []
    if "python" in only:
        lines += c.python_version()
    if "packages" in only:
        lines += c.package_versions()
    if "providers" in only:
        lines += c.providers(wanted)
    if "camera" in only:
        lines += c.camera()
    if "udev" in only:
        lines += c.udev_rules()
    if "base" in only:
        if args.robot is None:
            lines.append(c.Check("base", True, "not checked (give --robot R.toml to check its CAN or serial link)"))
        else:
            from runtime.config.robot import load_robot_config

            base = load_robot_config(args.robot).base
            lines += (c.serial_port(base.channel) if base.backend == "kobuki"
                      else c.can_interface(base.channel, base.interface))
    if "build" in only and args.build is not None:
        lines += c.build(args.build)
    for check in lines:
        print(check.line())
    failed = [x for x in lines if not x.ok]
    print(f"{len(lines) - len(failed)} ok, {len(failed)} failed")
    return EXIT_ERROR if failed else EXIT_OK
