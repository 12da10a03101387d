"""Read an ONNX file's graph inputs and outputs (names, dtypes, shapes) without the `onnx` package.

The robot install has onnxruntime but not onnx, and creating a session just to read a signature would load every
weight. An ONNX file is a protobuf `ModelProto`; this walks only the few fields that hold the signature and skips the
rest (initializers included) by their length prefix, so it is fast even on large graphs.
"""

from __future__ import annotations

from pathlib import Path

# TensorProto.DataType -> numpy-style name
ONNX_DTYPES = {
    1: "float32", 2: "uint8", 3: "int8", 4: "uint16", 5: "int16", 6: "int32", 7: "int64", 8: "string", 9: "bool",
    10: "float16", 11: "float64", 12: "uint32", 13: "uint64", 16: "bfloat16",
}


class OnnxHeaderError(ValueError):
    """The bytes are not a readable ONNX model."""


def _varint(buf: bytes | memoryview, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= len(buf):
            raise OnnxHeaderError("truncated varint")
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7
        if shift > 70:
            raise OnnxHeaderError("varint too long")


def _fields(buf: bytes | memoryview):
    """Yield (field_number, wire_type, value) of one protobuf message; value is int or a memoryview slice."""
    pos, n = 0, len(buf)
    while pos < n:
        key, pos = _varint(buf, pos)
        field, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(buf, pos)
        elif wire == 1:
            value, pos = buf[pos : pos + 8], pos + 8
        elif wire == 2:
            length, pos = _varint(buf, pos)
            if pos + length > n:
                raise OnnxHeaderError("truncated field")
            value, pos = buf[pos : pos + length], pos + length
        elif wire == 5:
            value, pos = buf[pos : pos + 4], pos + 4
        else:
            raise OnnxHeaderError(f"unsupported wire type {wire}")
        yield field, wire, value


def _value_info(buf: memoryview) -> dict:
    name, dtype, shape = "", "unknown", None
    for f, _, v in _fields(buf):
        if f == 1:
            name = bytes(v).decode()
        elif f == 2:  # TypeProto
            for tf, _, tv in _fields(v):
                if tf == 1:  # tensor_type
                    shape = []
                    for sf, _, sv in _fields(tv):
                        if sf == 1:
                            dtype = ONNX_DTYPES.get(sv, f"onnx:{sv}")
                        elif sf == 2:  # TensorShapeProto
                            for df, _, dv in _fields(sv):
                                if df != 1:
                                    continue
                                dim: int | str | None = None
                                for xf, _, xv in _fields(dv):
                                    if xf == 1:
                                        dim = int(xv)
                                    elif xf == 2:
                                        dim = bytes(xv).decode()
                                shape.append(dim)
    return {"name": name, "dtype": dtype, "shape": shape}


def read_signature(path: Path) -> dict:
    """Return {"inputs": [...], "outputs": [...], "metadata": {...}} of an ONNX file; initializers are not inputs."""
    data = memoryview(Path(path).read_bytes())
    graph = None
    metadata: dict[str, str] = {}
    try:
        for f, wire, v in _fields(data):
            if f == 7 and wire == 2:
                graph = v
            elif f == 14 and wire == 2:  # metadata_props (StringStringEntryProto)
                k = val = ""
                for ef, _, ev in _fields(v):
                    if ef == 1:
                        k = bytes(ev).decode()
                    elif ef == 2:
                        val = bytes(ev).decode()
                metadata[k] = val
        if graph is None:
            raise OnnxHeaderError("no graph")
        inits: set[str] = set()
        inputs, outputs = [], []
        for f, _, v in _fields(graph):
            if f == 5:  # initializer TensorProto, name is field 8
                for tf, _, tv in _fields(v):
                    if tf == 8:
                        inits.add(bytes(tv).decode())
            elif f == 11:
                inputs.append(_value_info(v))
            elif f == 12:
                outputs.append(_value_info(v))
    except (UnicodeDecodeError, IndexError) as exc:
        raise OnnxHeaderError(str(exc)) from exc
    return {"inputs": [i for i in inputs if i["name"] not in inits], "outputs": outputs, "metadata": metadata}
