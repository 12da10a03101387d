"""`OnnxMemoryNetworks`: `MemoryNetworks` over the ORT sessions of a build (artifacts instance_encoder, zone_encoder,
merge_discriminator). Its fingerprint is the artifacts' sha256, so saved maps are tied to the weights.

The instance encoder's `features` dtype is read from its session: builds exported since the memory hands over its
float16 rows take tensor(float16) (the graph casts them to float32 first); older builds take tensor(float) and are
fed float32 as before.
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from runtime.errors import ConfigError

ARTIFACTS = ("instance_encoder", "zone_encoder", "merge_discriminator")
_FEATURE_TYPES = {"tensor(float)": np.dtype(np.float32), "tensor(float16)": np.dtype(np.float16)}


def _input_dtype(session: Any, name: str) -> np.dtype:
    """The numpy dtype of the session's input `name` (float32 or float16); ConfigError for any other type."""
    for inp in session.get_inputs():
        if inp.name == name:
            dt = _FEATURE_TYPES.get(inp.type)
            if dt is None:
                raise ConfigError(f"instance_encoder input {name!r} is {inp.type}, not tensor(float) or "
                                  "tensor(float16); re-export the build")
            return dt
    raise ConfigError(f"instance_encoder has no input {name!r}; re-export the build with the memory networks")


class OnnxMemoryNetworks:
    """The memory's three networks run by onnxruntime. `sessions` maps artifact name -> InferenceSession."""

    def __init__(self, sessions: dict[str, Any], feature_dim: int, fingerprint: str | None = None) -> None:
        missing = [a for a in ARTIFACTS if a not in sessions]
        if missing:
            raise ConfigError(f"memory networks need the artifacts {missing}; export a build that contains them")
        self.sessions = sessions
        self.feature_dim = int(feature_dim)
        self._fingerprint = fingerprint or "unhashed-sessions"
        self.instance_feature_dtype = _input_dtype(sessions["instance_encoder"], "features")

    @classmethod
    def from_build(cls, build: Any, factory: Any = None) -> OnnxMemoryNetworks:
        """Sessions from `factory.session(name)` (runtime.artifacts.sessions.SessionFactory) or plain ORT sessions."""
        sessions = {}
        for name in ARTIFACTS:
            if not build.has(name):
                raise ConfigError(f"build {build.root} has no '{name}' artifact; re-export it with the memory networks")
            if factory is not None:
                sessions[name] = factory.session(name)
            else:
                import onnxruntime as ort

                sessions[name] = ort.InferenceSession(str(build.path(name)), providers=["CPUExecutionProvider"])
        digest = hashlib.sha256()
        for name in ARTIFACTS:
            digest.update(f"{name}:{build.artifact(name).get('sha256', '')};".encode())
        return cls(sessions, build.feature_dim, "sha256:" + digest.hexdigest())

    def fingerprint(self) -> str:
        return self._fingerprint

    def _run(self, name: str, feeds: dict[str, np.ndarray]) -> np.ndarray:
        return np.asarray(self.sessions[name].run(None, feeds)[0], dtype=np.float32)

    def encode_instances(self, features: np.ndarray, pos_features: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return self._run("instance_encoder", _set_feeds(features, pos_features, mask, self.instance_feature_dtype))

    def encode_zones(self, features: np.ndarray, pos_features: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return self._run("zone_encoder", _set_feeds(features, pos_features, mask))

    def discriminate(self, old_features: np.ndarray, new_features: np.ndarray, delta: np.ndarray) -> np.ndarray:
        return self._run(
            "merge_discriminator",
            {
                "old_features": np.ascontiguousarray(old_features, np.float32),
                "new_features": np.ascontiguousarray(new_features, np.float32),
                "delta": np.ascontiguousarray(delta, np.float32),
            },
        )


def _set_feeds(features: np.ndarray, pos_features: np.ndarray, mask: np.ndarray,
               feature_dtype: type | np.dtype = np.float32) -> dict[str, np.ndarray]:
    return {
        "features": np.ascontiguousarray(features, feature_dtype),
        "pos_features": np.ascontiguousarray(pos_features, np.float32),
        "mask": np.ascontiguousarray(mask, bool),
    }
