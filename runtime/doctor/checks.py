"""The checks of `dynam3d doctor`. Each returns `Check` lines: ok, or what is wrong and the command that fixes it.

They read the machine as it is (sysfs, /dev, udev rules, the installed packages, real onnxruntime sessions) and
change nothing. Parts that are absent give a clear "not found" line; whether absence fails depends on the robot
file (a CAN robot needs its CAN interface, a Kobuki its serial port; every robot needs a camera).
"""

from __future__ import annotations

import base64
import ctypes.util
import grp
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

# a 90-byte ONNX model, y = Relu(x) on float[1, 4] (opset 13), to prove a provider loads and runs
_RELU_ONNX = base64.b64decode("CAgSDmR5bmFtM2QtZG9jdG9yOkAKDAoBeBIBeSIEUmVsdRIGZG9jdG9yWhMKAXgSDgoMCAESCAoCCAEKAggEYhMK"
                              "AXkSDgoMCAESCAoCCAEKAggEQgQKABAN")
PACKAGES = ("numpy", "scipy", "onnxruntime", "onnxruntime-gpu", "python-can", "cantools", "pyserial", "tokenizers",
            "mcap", "pyrealsense2", "eclipse-zenoh")
UDEV_DIRS = (Path("/etc/udev/rules.d"), Path("/lib/udev/rules.d"), Path("/usr/lib/udev/rules.d"))
AGILEX_BITRATE = 500000


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    detail: str

    def line(self) -> str:
        return f"{'ok  ' if self.ok else 'FAIL'} {self.name}: {self.detail}"


def python_version() -> list[Check]:
    v = sys.version_info
    ok = v >= (3, 10)
    return [Check("python", ok, f"{sys.version.split()[0]} at {sys.executable}" if ok else
                  f"{sys.version.split()[0]} is too old; install Python 3.10 or newer")]


def package_versions() -> list[Check]:
    found = []
    for name in PACKAGES:
        try:
            found.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            continue
    try:
        found.insert(0, f"dynam3d-edge {metadata.version('dynam3d-edge')}")
    except metadata.PackageNotFoundError:
        found.insert(0, "dynam3d-edge (not installed as a package: run from a checkout)")
    return [Check("packages", True, ", ".join(found))]


def providers(wanted: list[str]) -> list[Check]:
    """Each provider in `wanted` (onnxruntime names) must create a session that really runs on it."""
    try:
        import numpy as np
        import onnxruntime as ort
    except ImportError:
        return [Check("onnxruntime", False, "not installed; pip install 'dynam3d-edge[cpu]' (or [gpu] on a GPU)")]
    available = ort.get_available_providers()
    out = [Check("onnxruntime", True, f"{ort.__version__}, providers in this wheel: {', '.join(available)}")]
    for name in wanted:
        if name not in available:
            fix = ("install onnxruntime-gpu instead of onnxruntime ([gpu] extra)" if name != "CPUExecutionProvider"
                   else "reinstall onnxruntime")
            out.append(Check(f"provider {name}", False, f"not in this onnxruntime build; {fix}"))
            continue
        try:
            opts = ort.SessionOptions()
            opts.log_severity_level = 3
            session = ort.InferenceSession(_RELU_ONNX, opts, providers=[name])
            y = session.run(None, {"x": np.array([[-1.0, 0.0, 1.0, 2.0]], np.float32)})[0]
            used = session.get_providers()[0]
        except Exception as exc:  # noqa: BLE001 - a provider whose libraries are missing fails here, with ORT's text
            out.append(Check(f"provider {name}", False, f"a session could not be created: {str(exc)[:200]}; check "
                                                        "the CUDA/cuDNN/TensorRT libraries below"))
            continue
        ok = used == name and y.tolist() == [[0.0, 0.0, 1.0, 2.0]]
        out.append(Check(f"provider {name}", ok, "a session loads and runs" if ok else
                         f"the session fell back to {used}; its libraries did not load (see below)"))
    if any(p in wanted for p in ("CUDAExecutionProvider", "TensorrtExecutionProvider")):
        for lib in ("cudart", "cublas", "cudnn", "nvinfer"):
            path = ctypes.util.find_library(lib)
            out.append(Check(f"library lib{lib}", path is not None, path or
                             "not found on the loader path; install CUDA/cuDNN/TensorRT (JetPack ships them) or "
                             "add their lib folder to LD_LIBRARY_PATH"))
    return out


def camera() -> list[Check]:
    """A RealSense on USB3 with its firmware version (pyrealsense2's context)."""
    try:
        import pyrealsense2 as rs
    except ImportError:
        return [Check("camera", False, "pyrealsense2 not found; pip install 'dynam3d-edge[realsense]'")]
    devices = list(rs.context().query_devices())
    if not devices:
        return [Check("camera", False, "RealSense not found (pyrealsense2 lists no device); connect it to a USB3 "
                                       "port (blue) and check `rs-enumerate-devices`")]
    out = []
    for dev in devices:
        info = {k: dev.get_info(getattr(rs.camera_info, k)) if dev.supports(getattr(rs.camera_info, k)) else "?"
                for k in ("name", "serial_number", "firmware_version", "usb_type_descriptor")}
        usb3 = info["usb_type_descriptor"].startswith("3")
        out.append(Check(f"camera {info['serial_number']}", usb3,
                         f"{info['name']}, firmware {info['firmware_version']}, USB {info['usb_type_descriptor']}"
                         + ("" if usb3 else ": on USB2 depth and colour fail at 30 Hz; use a USB3 port and cable")))
    return out


def udev_rules(dirs: tuple[Path, ...] = UDEV_DIRS) -> list[Check]:
    """The RealSense udev rules (without them only root opens the camera)."""
    found = [p for d in dirs if d.is_dir() for p in sorted(d.glob("*realsense*.rules"))]
    if found:
        return [Check("udev rules", True, ", ".join(str(p) for p in found))]
    return [Check("udev rules", False, "no RealSense udev rules found (99-realsense-libusb.rules); install them from "
                                       "librealsense's config/ folder into /etc/udev/rules.d and run "
                                       "`sudo udevadm control --reload-rules && sudo udevadm trigger`")]


def can_bitrate(channel: str) -> int | None:
    """The bitrate `ip -details` reports for a CAN interface (None: unknown, or a vcan)."""
    ip = shutil.which("ip")
    if ip is None:
        return None
    out = subprocess.run([ip, "-details", "-json", "link", "show", "dev", channel], capture_output=True, text=True,
                         timeout=5)
    if out.returncode != 0:
        return None
    return parse_bitrate(out.stdout)


def parse_bitrate(ip_json: str) -> int | None:
    """`ip -details -json link show` output -> linkinfo.info_data.bittiming.bitrate."""
    try:
        link = json.loads(ip_json)[0]
        return int(link["linkinfo"]["info_data"]["bittiming"]["bitrate"])
    except (ValueError, LookupError, TypeError):
        return None


def can_interface(channel: str, interface: str, sys_net: Path = Path("/sys/class/net"),
                  bitrate: int | None = None) -> list[Check]:
    """A SocketCAN interface present, up, at the AgileX bitrate; a python-can virtual bus by sending a frame."""
    if interface == "virtual":
        import can

        with can.Bus(interface="virtual", channel=f"doctor-{channel}", receive_own_messages=True) as bus:
            bus.send(can.Message(arbitration_id=0x421, data=[1], is_extended_id=False))
            echoed = bus.recv(1.0) is not None
        return [Check(f"CAN {channel}", echoed, "python-can virtual bus (in-process, no hardware): a frame goes round"
                      if echoed else "python-can virtual bus did not deliver a frame; reinstall python-can")]
    if interface == "slcan":
        return serial_port(channel)
    node = sys_net / channel
    if not node.exists():
        return [Check(f"CAN {channel}", False, f"interface not found in {sys_net}; plug in the CAN adapter, then "
                      f"`sudo ip link set {channel} up type can bitrate {AGILEX_BITRATE} restart-ms 100`")]
    state = (node / "operstate").read_text().strip() if (node / "operstate").exists() else "unknown"
    flags = int((node / "flags").read_text().strip(), 16) if (node / "flags").exists() else 0
    up = state == "up" or bool(flags & 0x1)  # IFF_UP: a CAN link with no peer reports operstate "unknown"
    out = [Check(f"CAN {channel}", up, f"present, {state}" if up else
                 f"present but down; `sudo ip link set {channel} up type can bitrate {AGILEX_BITRATE} restart-ms 100`")]
    rate = bitrate if bitrate is not None else can_bitrate(channel)
    if rate is None:
        out.append(Check(f"CAN {channel} bitrate", True, "not reported (a vcan has none); AgileX bases need 500000"))
    else:
        ok = rate == AGILEX_BITRATE
        out.append(Check(f"CAN {channel} bitrate", ok, f"{rate} bit/s" + ("" if ok else
                         f"; AgileX bases talk at {AGILEX_BITRATE}: `sudo ip link set {channel} down && sudo ip link "
                         f"set {channel} up type can bitrate {AGILEX_BITRATE} restart-ms 100`")))
    return out


def serial_port(path: str) -> list[Check]:
    """The serial device exists and this user may open it (the `dialout` group on Debian/Ubuntu)."""
    p = Path(path)
    if not p.exists():
        return [Check(f"serial {path}", False, "not found; plug in the base's USB cable and check `ls /dev/tty*` "
                                               "(a udev rule gives it a stable name such as /dev/kobuki)")]
    if os.access(p, os.R_OK | os.W_OK):
        return [Check(f"serial {path}", True, "present, readable and writable by this user")]
    try:
        group = grp.getgrgid(p.stat().st_gid).gr_name
    except KeyError:
        group = str(p.stat().st_gid)
    return [Check(f"serial {path}", False, f"present but not writable by this user; `sudo usermod -aG {group} "
                                           f"$USER`, then log out and in again")]


def build(path: str) -> list[Check]:
    """The build's hashes and signatures, as `dynam3d run` checks them at start."""
    from runtime.artifacts.manifest import load_build
    from runtime.errors import Dynam3DError

    try:
        b = load_build(Path(path))
    except Dynam3DError as exc:
        return [Check(f"build {path}", False, str(exc))]
    return [Check(f"build {path}", True, f"verified: {b.preset} preset, {b.compat} profile")]
