"""Where a build's memory and VLM weights came from, and the compat profile that follows (issue 18).

Written into the manifest as `weights_source`; the runtime reads it back (runtime/artifacts/manifest.py keeps the
same three names, since export may not import runtime; tests/test_memory_profile_default.py checks they agree).
"""

from __future__ import annotations

WEIGHTS_VLN = "vln-checkpoint"  # trained VLN weights: they expect the reference's inputs (reference §11)
WEIGHTS_PRETRAINING = "pretraining-checkpoint"  # dynam3d.pth without the VLN heads
WEIGHTS_RANDOM = "random-init"  # tiny/demo builds: random memory and VLM heads


def weights_source_of(sources: dict) -> str:
    """The weights' origin from the export sources (`vln_ckpt`, `dynam3d_ckpt`: paths or None)."""
    if sources.get("vln_ckpt"):
        return WEIGHTS_VLN
    if sources.get("dynam3d_ckpt"):
        return WEIGHTS_PRETRAINING
    return WEIGHTS_RANDOM


def default_compat_for(weights_source: str) -> str:
    """`reference` only for VLN-checkpoint weights, else `paper`."""
    return "reference" if weights_source == WEIGHTS_VLN else "paper"
