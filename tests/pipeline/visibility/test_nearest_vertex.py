"""``nearest_vertex_distance`` (the joints' depth under the skin in ``point_flags``) equals the
brute-force table's minimum bit for bit, on a posed Anny body and on points off the body."""
from __future__ import annotations

import numpy as np
import torch

from pipeline.body.model import BodyModel, BodyParams
from pipeline.visibility.ground_truth import nearest_vertex_distance


def test_equals_the_brute_force_minimum_exactly():
    model = BodyModel()
    rng = np.random.default_rng(0)
    for _ in range(3):
        p = BodyParams.neutral(1)
        p.pose[:] = torch.from_numpy(rng.normal(0, 0.3, p.pose.shape)).float()
        out = model(p)
        V = out.vertices[0].double().numpy()
        P = np.concatenate([out.joints[0].double().numpy(), out.keypoints[0].double().numpy(),
                            V[rng.integers(0, len(V), 5)],  # on a vertex: distance 0
                            V[rng.integers(0, len(V), 5)] + rng.normal(0, 1e-4, (5, 3)),  # near-ties
                            rng.normal(0, 2, (5, 3))])
        brute = np.sqrt(((P[:, None] - V[None]) ** 2).sum(-1).min(1))
        assert np.array_equal(nearest_vertex_distance(P, V), brute)
        assert np.array_equal(nearest_vertex_distance(P, V.copy()), brute)  # a new array: a new tree
    assert nearest_vertex_distance(np.zeros((0, 3)), V).shape == (0,)
