"""Parity of an exported graph against PyTorch (max abs error, min cosine) and of a quantized decoder against fp32."""

from __future__ import annotations

import numpy as np
import onnxruntime as ort
import torch


def session(path, fp16: bool = False) -> ort.InferenceSession:
    """A plain CPU session for parity checks (ORT_ENABLE_ALL, as the runtime uses; ORT_ENABLE_EXTENDED for fp16
    graphs, as the runtime uses on CPU: ORT 1.32's CPU layout transforms crash creating the fp16 memory CLIP)."""
    so = ort.SessionOptions()
    so.graph_optimization_level = (ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED if fp16
                                   else ort.GraphOptimizationLevel.ORT_ENABLE_ALL)
    so.log_severity_level = 3
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def worse(current: float, new: float, larger_is_worse: bool = True) -> float:
    """max (or min) that lets NaN win, so a NaN output can never look like perfect parity."""
    if not np.isfinite(new) or not np.isfinite(current):
        return float("nan") if (np.isnan(new) or np.isnan(current)) else float("inf")
    return max(current, new) if larger_is_worse else min(current, new)


def compare(ref: np.ndarray, got: np.ndarray) -> tuple[float, float]:
    """(max |ref - got|, min cosine over the last axis) of two arrays of the same shape."""
    ref = np.asarray(ref, np.float64)
    got = np.asarray(got, np.float64)
    if ref.shape != got.shape:
        raise ValueError(f"shape {got.shape} from ONNX, {ref.shape} from torch")
    err = float(np.abs(ref - got).max()) if ref.size else 0.0
    a, b = ref.reshape(-1, ref.shape[-1]), got.reshape(-1, got.shape[-1])
    den = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1)
    cos = np.where(den > 0, (a * b).sum(1) / np.maximum(den, 1e-30), 1.0)
    return err, float(cos.min()) if cos.size else 1.0


def graph_parity(module: torch.nn.Module, sess: ort.InferenceSession, cases: list[dict[str, np.ndarray]]) -> dict:
    """Run each case (input name -> array) through torch and ORT; worst error and cosine over all outputs."""
    worst_err, worst_cos, sizes = 0.0, 1.0, []
    out_names = [o.name for o in sess.get_outputs()]
    for case in cases:
        with torch.no_grad():
            ref = module(*[torch.from_numpy(v) for v in case.values()])
        ref = ref if isinstance(ref, tuple) else (ref,)
        got = sess.run(out_names, case)
        for r, g in zip(ref, got):
            err, cos = compare(r.numpy(), g)
            worst_err, worst_cos = worse(worst_err, err), worse(worst_cos, cos, larger_is_worse=False)
        sizes.append({k: list(v.shape) for k, v in case.items()})
    return {"vs": "torch", "max_abs_err": worst_err, "min_cosine": worst_cos, "cases": len(cases), "shapes": sizes}
