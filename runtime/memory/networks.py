"""`MemoryNetworks`: the three learned parts of the memory behind one small batched interface.

Implemented by ORT sessions of a build (`onnx_networks.py`) and, in tests, by the torch modules of `models/`.
An implementation may name the dtype its instance encoder takes its per-point features in (`instance_feature_dtype`,
float32 when absent): the memory stores them as float16 and hands them over as they are when the encoder takes
float16 (a build exported with a float16 `features` input casts them inside the graph), without a host cast.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class MemoryNetworks(Protocol):
    """Batched calls in, numpy float32 arrays out (the instance features in `instance_feature_dtype(self)`). Masks
    are bool with True = real token, padding False."""

    feature_dim: int

    def encode_instances(self, features: np.ndarray, pos_features: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """features [B,N,D], pos_features [B,N,7], mask [B,N] -> embedding [B,D]."""
        ...

    def encode_zones(self, features: np.ndarray, pos_features: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """features [B,N,D], pos_features [B,N,4], mask [B,N] -> embedding [B,D]."""
        ...

    def discriminate(self, old_features: np.ndarray, new_features: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """old_features [P,D], new_features [P,D], delta [P,3] (new centre - old centre) -> logits [P,2]."""
        ...


def network_fingerprint(networks: MemoryNetworks) -> str:
    """A string naming the networks' weights, saved with a memory so a map is never reused with other weights.

    Implementations may define `fingerprint` (a string, e.g. the artifacts' sha256); otherwise the class name is used.
    """
    fp = getattr(networks, "fingerprint", None)
    if callable(fp):
        fp = fp()
    return str(fp) if fp else f"unfingerprinted:{type(networks).__name__}"


def instance_feature_dtype(networks: MemoryNetworks) -> np.dtype:
    """The dtype the instance encoder's per-point `features` go in: the networks' `instance_feature_dtype` (float16
    or float32), float32 when they do not say (every implementation before float16 inputs existed)."""
    dt = np.dtype(getattr(networks, "instance_feature_dtype", np.float32))
    if dt not in (np.float16, np.float32):
        raise ValueError(f"instance_feature_dtype must be float16 or float32, got {dt}")
    return dt
