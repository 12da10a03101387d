"""Hashes of `Memory.state()` after the static and dynamic fixtures, in both profiles, with the Scout's [memory]
bounds (density bound on) and without: run before and after a change that claims to keep maps the same.

`python -m tests.memory_state_hash` prints one line per (fixture, profile, config). The networks fold every input
(features, per-point codes, mask) into their outputs, so a change in what the memory feeds them shows.
"""

from __future__ import annotations

import hashlib
from dataclasses import replace
from pathlib import Path

import numpy as np

from runtime.config.robot import load_robot_config
from runtime.memory import Memory
from runtime.memory.config import MemoryConfig
from runtime.sources.tum import TumFolder
from tests.test_memory_support import OracleNetworks, cell_labels, onehot_features

DIM = 32
DATA = Path(__file__).resolve().parent / "data"


class SensitiveNetworks(OracleNetworks):
    """Oracle networks whose embeddings also carry the masked sums of the per-point codes."""

    def encode_instances(self, features, pos_features, mask):
        out = super().encode_instances(features, pos_features, mask)
        m = mask.astype(np.float32)[..., None]
        out[:, :7] += 1e-3 * (pos_features * m).sum(axis=1)
        return out

    def encode_zones(self, features, pos_features, mask):
        out = super().encode_zones(features, pos_features, mask)
        m = mask.astype(np.float32)[..., None]
        out[:, :4] += 1e-3 * (pos_features * m).sum(axis=1)
        return out


def state_hash(mem: Memory) -> str:
    h = hashlib.sha256()
    for k, v in sorted(mem.state().items()):
        h.update(k.encode())
        h.update(str(v.dtype).encode() + str(v.shape).encode())
        h.update(np.ascontiguousarray(v).tobytes())
    return h.hexdigest()[:16]


def hashes() -> dict[str, str]:
    scout = replace(load_robot_config("scout_mini_d435i").memory.memory_config(DIM))
    out = {}
    for fixture in ("static", "dynamic"):
        frames = list(TumFolder(DATA / fixture))
        for profile in ("paper", "reference"):
            for name, cfg in (("default", MemoryConfig(feature_dim=DIM)), ("scout", scout)):
                mem = Memory(SensitiveNetworks(DIM), profile, cfg)
                for f in frames:
                    labels = cell_labels(f)
                    mem.update(f, onehot_features(labels, DIM), labels)
                out[f"{fixture} {profile} {name}"] = state_hash(mem)
    return out


if __name__ == "__main__":
    for k, v in hashes().items():
        print(k, v)
