"""One pybullet body (visual and collision shape) per layout `Part`: what `SimWorld` builds its scene from."""

from __future__ import annotations

import numpy as np

from runtime.errors import ConfigError
from sim._pybullet import load_pybullet
from sim.layout import Part

p = load_pybullet()


def create_body(part: Part, anchor: np.ndarray, cid: int) -> int:
    """A static (mass 0) body for `part` at `anchor` + its offset in pybullet client `cid`; returns its body id."""
    rgba = [*part.rgb, 1.0]
    if part.shape == "box":
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=part.half_extents, rgbaColor=rgba, physicsClientId=cid)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=part.half_extents, physicsClientId=cid)
    elif part.shape == "cylinder":
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=part.radius, length=part.length, rgbaColor=rgba,
                                  physicsClientId=cid)
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=part.radius, height=part.length, physicsClientId=cid)
    elif part.shape == "sphere":
        vis = p.createVisualShape(p.GEOM_SPHERE, radius=part.radius, rgbaColor=rgba, physicsClientId=cid)
        col = p.createCollisionShape(p.GEOM_SPHERE, radius=part.radius, physicsClientId=cid)
    else:
        raise ConfigError(f"unknown sim part shape {part.shape!r}; use box, cylinder or sphere")
    pos = (anchor + np.asarray(part.offset)).tolist()
    return p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis, basePosition=pos,
                             physicsClientId=cid)
