"""Issue 18: the paper profile never merges a new 2D instance into a proposal more than 1 m away (the public code has
no distance gate, §11 row 8), so an object that appears at a new place becomes a new instance."""

from __future__ import annotations

import numpy as np

from runtime.compat import get_compat
from runtime.memory.instances import decide_merges
from runtime.memory.layers import RowTable

D = 8


class AlwaysSame:
    """A discriminator that calls every pair the same object (what random weights often do)."""

    feature_dim = D

    def discriminate(self, old, new, delta):
        return np.tile(np.array([[0.0, 1.0]], np.float32), (old.shape[0], 1))


def table_with(centres: list[tuple[float, float, float]]) -> RowTable:
    t = RowTable(D)
    for i, c in enumerate(centres):
        t.create(np.zeros(D, np.float32), np.array(c, np.float32), np.array([i], np.int64), 0)
    return t


def test_gate_keeps_far_proposals_apart_and_only_in_paper():
    inst = table_with([(0.0, 0.0, 0.5), (5.0, 0.0, 0.5)])
    new_centres = np.array([[0.6, 0.0, 0.5], [2.4, 0.0, 0.5]], np.float32)  # 0.6 m and 2.4 m from instance 0
    feats = np.zeros((2, D), np.float32)
    gate = get_compat("paper").merge_max_distance_m
    assert gate == 1.0 and get_compat("reference").merge_max_distance_m is None
    assert decide_merges(AlwaysSame(), inst, feats, new_centres, 2, max_distance_m=gate).tolist() == [0, -1]
    assert decide_merges(AlwaysSame(), inst, feats, new_centres, 2, max_distance_m=None).tolist() == [0, 0]
