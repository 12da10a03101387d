"""Add a user's FastSAM (YOLOv8-seg) ONNX to a build after checking its signature against the contract."""

from __future__ import annotations

import shutil
from pathlib import Path

import onnx

from export.errors import ExportError
from export.onnx_io import signature


def check_fastsam(path: Path) -> dict:
    """Refuse a graph that is not `images [1,3,S,S]` -> `output0 [1,37,A]`, `output1 [1,32,S/4,S/4]`."""
    try:
        onnx.load(str(path), load_external_data=False)
    except Exception as exc:
        raise ExportError(f"--fastsam-onnx {path}: not an ONNX model ({exc})") from exc
    sig = signature(path)
    ins, outs = sig["inputs"], sig["outputs"]
    why = None
    if len(ins) != 1 or ins[0]["name"] != "images" or len(ins[0]["shape"]) != 4 or ins[0]["shape"][1] != 3:
        why = f"input must be images [1,3,S,S], got {[(i['name'], i['shape']) for i in ins]}"
    elif [o["name"] for o in outs] != ["output0", "output1"]:
        why = f"outputs must be output0, output1; got {[o['name'] for o in outs]}"
    elif outs[0]["shape"][1] != 37 or outs[1]["shape"][1] != 32:
        why = (f"output0 must be [1,37,A] (4 box + 1 class + 32 coefficients: a one-class FastSAM) and output1 "
               f"[1,32,S/4,S/4]; got {outs[0]['shape']} and {outs[1]['shape']}")
    else:
        s = ins[0]["shape"][2]
        if isinstance(s, int) and isinstance(outs[1]["shape"][2], int) and outs[1]["shape"][2] * 4 != s:
            why = f"output1 is {outs[1]['shape']}, expected S/4 = {s // 4} for input size {s}"
    if why:
        raise ExportError(f"--fastsam-onnx {path}: {why}; export it with ultralytics (format='onnx', opset=17)")
    return sig


def add_fastsam(src: Path, root: Path) -> Path:
    """Copy the checked graph into the build as fastsam.onnx (single file; external data is not supported here)."""
    check_fastsam(Path(src))
    dst = root / "fastsam.onnx"
    shutil.copyfile(src, dst)
    return dst
