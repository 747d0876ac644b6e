"""Yaw + translation registration of candidate bodies onto points (pipeline/estimation/registration.py)
on real Anny surfaces: a body turned head to foot and moved is found again from the four yaw starts;
the rigid move carried to BodyParams poses the same surface."""
import math

import numpy as np
import pytest
import torch

from pipeline.body.model import BodyParams
from pipeline.body.surface import downsampled_surface
from pipeline.estimation.fusion import surface_forward
from pipeline.estimation.registration import align_yaw, apply_alignment, rotation_z


def _lying() -> BodyParams:
    """A person lying on their back (body axis along world X), knees a little bent, on a bed top at 0.6 m."""
    pose = torch.zeros(1, 19, 3)
    pose[0, 13, 0] = 0.6  # one knee
    return BodyParams(pose, torch.tensor([[0.0, -0.5 * math.pi, 0.0]]), torch.tensor([[0.3, 1.2, 0.7]]),
                      torch.full((1, 6), 0.5))


@pytest.fixture(scope="module")
def forward(body_model):
    return surface_forward(body_model, downsampled_surface())


def test_apply_alignment_moves_the_surface_rigidly(forward):
    body = _lying()
    rot = rotation_z(torch.tensor([2.3], dtype=torch.float64))
    t = torch.tensor([[0.4, -0.2, 0.05]], dtype=torch.float64)
    with torch.no_grad():
        v = forward(body).double()
        moved = forward(apply_alignment(body, rot, t).to(torch.float32)).double()
    np.testing.assert_allclose(moved.numpy(), (v @ rot.transpose(-1, -2) + t[:, None, :]).numpy(), atol=2e-5)


def test_a_body_turned_head_to_foot_is_aligned_again(forward):
    """The truth is the candidate turned by 170 deg about Z and shifted 30 cm; 30 of its surface
    points (2 cm noise) are measured. From the identity start alone ICP stays near the wrong heading;
    from the four starts the alignment recovers the turn to a few degrees and the RMS drops to the noise."""
    body = _lying()
    with torch.no_grad():
        cand = forward(body).double()  # (1, n, 3)
    turn = rotation_z(torch.tensor([math.radians(170.0)], dtype=torch.float64))
    c = cand[0].mean(0)
    shift = torch.tensor([0.3, -0.1, 0.0], dtype=torch.float64)
    truth = (cand[0] - c) @ turn[0].T + c + shift
    rng = np.random.default_rng(3)
    idx = rng.choice(truth.shape[0], 30, replace=False)
    pts = truth[idx] + torch.as_tensor(rng.normal(0, 0.02, (30, 3)))
    one = align_yaw(cand, pts, starts=(0.0,))
    four = align_yaw(cand, pts)
    assert four.rms_after[0] < 0.04 and four.rms_after[0] < 0.5 * one.rms_after[0]
    assert four.rms_before[0] > 0.1
    yaw = math.degrees(math.atan2(four.rotation[0, 1, 0], four.rotation[0, 0, 0]))
    assert abs(yaw - 170.0) < 8.0
    aligned = cand[0] @ four.rotation[0].T + four.translation[0]
    # the whole surface, not only the measured points (a few cm of slide along the body: point-to-point
    # ICP on every 4th vertex; the local fusion that follows takes it up)
    assert (aligned - truth).norm(dim=1).mean() < 0.08
    # a rotation about Z only, and the batch is per candidate
    assert torch.allclose(four.rotation[0, 2], torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    two = align_yaw(torch.cat([cand, cand]), pts)
    assert torch.allclose(two.rotation[0], two.rotation[1]) and torch.allclose(two.translation[0], four.translation[0])
