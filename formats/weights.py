"""Where a build's memory and VLM weights came from, and the compat profile that follows from it.

The export writes it into the manifest as `weights_source`; the runtime reads it back to pick the default compat
profile. Both import it from here, so the names and the rule exist once.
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
    """`reference` only for VLN-checkpoint weights (trained on the public code's inputs), else `paper`.

    Weights that never saw the reference's inputs have no reason to get its 24x24 depth from image row 0, whose
    weak culling leaves moved objects in the memory."""
    return "reference" if weights_source == WEIGHTS_VLN else "paper"
