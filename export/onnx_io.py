"""Thin helpers around `torch.onnx.export(dynamo=True)`: readable dynamic-axis names, metadata_props, signatures."""

from __future__ import annotations

import logging
import re
import warnings
from pathlib import Path

import onnx
import torch
from torch.export import Dim

log = logging.getLogger(__name__)

OPSET = 18
_ONNX_DTYPES = {1: "float32", 2: "uint8", 3: "int8", 6: "int32", 7: "int64", 9: "bool", 10: "float16", 11: "float64",
                16: "bfloat16"}


def export_module(module: torch.nn.Module, args: tuple, path: Path, input_names: list[str], output_names: list[str],
                  dynamic_axes: dict[str, dict[int, str]], external_data: bool = False) -> Path:
    """Export with dynamo at opset 18, give the dynamic axes the names in `dynamic_axes`, save to `path`."""
    module = module.eval()
    flat_names = list(input_names)
    has_list = isinstance(args[-1], (list, tuple))
    n_plain = len(args) - 1 if has_list else len(args)
    expected = n_plain + (len(args[-1]) if has_list else 0)
    if len(flat_names) != expected:
        raise ValueError(f"{len(flat_names)} input names for {expected} inputs")
    axes = lambda n: {ax: Dim.DYNAMIC for ax in dynamic_axes.get(n, {})}  # noqa: E731
    dyn: tuple = tuple(axes(n) for n in flat_names[:n_plain])
    if has_list:
        dyn = dyn + ([axes(n) for n in flat_names[n_plain:]],)
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        prog = torch.onnx.export(module, args, None, dynamo=True, opset_version=OPSET, input_names=flat_names,
                                 output_names=output_names, dynamic_shapes=dyn, verbose=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    if external_data:
        prog.save(str(path), external_data=True)
    else:
        prog.save(str(path), external_data=False)
    _rename_dims(path, dynamic_axes)
    return path


def _rename_dims(path: Path, dynamic_axes: dict[str, dict[int, str]]) -> None:
    """Replace the exporter's auto symbols (s29, s69...) by the axis names we chose, in inputs, outputs, value_info."""
    model = onnx.load(str(path), load_external_data=False)
    g = model.graph
    mapping: dict[str, str] = {}
    for vi in g.input:
        for ax, name in dynamic_axes.get(vi.name, {}).items():
            dim = vi.type.tensor_type.shape.dim[ax]
            if dim.dim_param and dim.dim_param not in mapping:
                mapping[dim.dim_param] = name
    if not mapping:
        return
    pattern = re.compile(r"\b(" + "|".join(re.escape(k) for k in sorted(mapping, key=len, reverse=True)) + r")\b")
    for vi in list(g.input) + list(g.output) + list(g.value_info):
        for dim in vi.type.tensor_type.shape.dim:
            if dim.dim_param:
                dim.dim_param = pattern.sub(lambda m: mapping[m.group(1)], dim.dim_param)
    onnx.save(model, str(path))


def set_metadata(path: Path, metadata: dict[str, str]) -> None:
    """Write `metadata_props` (source checkpoint and sha256, preset, profile, args, version, git revision)."""
    model = onnx.load(str(path), load_external_data=False)
    del model.metadata_props[:]
    for k, v in sorted(metadata.items()):
        entry = model.metadata_props.add()
        entry.key, entry.value = k, str(v)
    onnx.save(model, str(path))


def signature(path: Path) -> dict:
    """Inputs and outputs of an ONNX file as [{name, dtype, shape}], int or named dims (what the manifest stores)."""
    model = onnx.load(str(path), load_external_data=False)
    inits = {i.name for i in model.graph.initializer}

    def one(vi) -> dict:
        t = vi.type.tensor_type
        shape = [d.dim_value if d.HasField("dim_value") else (d.dim_param if d.HasField("dim_param") else None)
                 for d in t.shape.dim]
        return {"name": vi.name, "dtype": _ONNX_DTYPES.get(t.elem_type, f"onnx:{t.elem_type}"), "shape": shape}

    return {"inputs": [one(v) for v in model.graph.input if v.name not in inits],
            "outputs": [one(v) for v in model.graph.output]}


def external_files(path: Path) -> list[Path]:
    """The external-data files an ONNX file refers to (relative to its folder)."""
    model = onnx.load(str(path), load_external_data=False)
    names = set()
    for t in model.graph.initializer:
        for e in t.external_data:
            if e.key == "location":
                names.add(e.value)
    return [path.parent / n for n in sorted(names)]
