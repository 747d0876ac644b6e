"""The learned estimator's flow, codec and training: exact round trips, the change of variables,
the same seed giving the same weights, and a resumed training ending where an uninterrupted one does."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.camera import look_at
from pipeline.estimation.flow import (FEATURE_DIM, ROOT_IMAGE_MAX, ROOT_LOG_DEPTH, TARGET_DIM, TARGET_SLICES,
                                      ConditionalFlow, FlowConfig, TargetCodec, Targets, camera_attitude,
                                      change_of_variables_error)
from pipeline.estimation.training import Trainer, TrainingConfig, keypoint_losses, load_weights
from pipeline.estimation.training_data import TrainingDataConfig, TrainingDataGenerator

SMALL = FlowConfig(transforms=2, hidden=(32,), context=16, context_hidden=32)


def test_codec_round_trip_is_exact_within_the_limits():
    codec = TargetCodec()
    y = (torch.randn(16, TARGET_DIM, generator=torch.Generator().manual_seed(0)) * 2).clamp(-6.0, 6.0)  # inside the clip
    t = codec.decode(y)
    assert torch.all(t.pose >= codec.lower - 1e-6) and torch.all(t.pose <= codec.lower + codec.range + 1e-6)
    R = t.rotation
    assert torch.allclose(R @ R.transpose(-1, -2), torch.eye(3).expand(16, 3, 3), atol=1e-5)
    assert torch.allclose(torch.det(R), torch.ones(16), atol=1e-5)
    t2 = codec.decode(codec.encode(t))
    for a, b in zip((t.pose, t.rotation, t.phenotype, t.root_cam), (t2.pose, t2.rotation, t2.phenotype, t2.root_cam)):
        assert torch.allclose(a, b, atol=1e-5)


def test_an_inference_decode_far_in_the_tail_stays_finite():
    """A draw far out in the base's tail (occ0212 of the BlazePose suite: a log depth whose exp
    overflows float32, then inf * 0 = NaN) decodes to a finite root inside the box when clamped;
    inside the box the clamp changes nothing."""
    codec = TargetCodec()
    y = torch.zeros(3, TARGET_DIM)
    root = TARGET_SLICES["root"]
    y[0, root] = torch.tensor([0.0, 0.0, 120.0])  # exp(120) = inf in float32
    y[1, root] = torch.tensor([-40.0, 25.0, -200.0])  # 0 depth, image position far off axis
    y[2, root] = torch.tensor([0.3, -0.2, 0.1])
    raw = codec.decode(y)
    assert not torch.isfinite(raw.root_cam[0]).all()  # what the clamp is for
    t = codec.decode(y, clamp_root=True)
    assert torch.isfinite(t.root_cam).all()
    assert t.root_cam[0, 2] == pytest.approx(np.exp(ROOT_LOG_DEPTH[1]), rel=1e-5)
    assert t.root_cam[1, 2] == pytest.approx(np.exp(ROOT_LOG_DEPTH[0]), rel=1e-5)
    assert t.root_cam[1, 0] / t.root_cam[1, 2] == pytest.approx(-ROOT_IMAGE_MAX, rel=1e-5)
    assert torch.equal(t.root_cam[2], raw.root_cam[2])


def test_camera_attitude_of_a_known_camera():
    T = look_at(np.array([0.0, -1.0, 1.2]), np.array([0.0, 0.0, 0.7]))
    h, p, r = camera_attitude(T)
    assert h == pytest.approx(1.2)
    assert p == pytest.approx(-np.arctan2(0.5, 1.0), abs=1e-9)  # looking down at 26.6 deg
    assert r == pytest.approx(0.0, abs=1e-9)


def test_the_density_and_the_sampler_agree():
    torch.manual_seed(0)
    flow = ConditionalFlow(SMALL)
    assert change_of_variables_error(flow, torch.randn(3, FEATURE_DIM)) < 1e-3


@pytest.fixture(scope="module")
def generator():
    return TrainingDataGenerator(TrainingDataConfig(bodies_per_batch=2, views_per_body=8))


def test_the_true_targets_give_zero_keypoint_losses(body_model, generator):
    batch = generator.generate(3)
    codec = TargetCodec()
    from pipeline.estimation.training import batch_tensors

    tb = batch_tensors(batch, codec)
    l2d, l3d = keypoint_losses(body_model, codec, tb["y"], tb["kp_true"], tb["in_frame"], tb["joints_cam"])
    assert float(l2d) < 2e-3 and float(l3d) < 2e-3  # the codec's clip at the joint limits only


def _train(out, steps, generator, model, max_seconds=None):
    cfg = TrainingConfig(steps=steps, keypoint_bodies=2, keypoint_samples=1, checkpoint_every=2, flow=SMALL, warmup=2)
    tr = Trainer(out, cfg, lambda k: generator.generate(100 + k), model=model, log=lambda m: None)
    tr.run(max_seconds)
    return tr


def test_same_seed_same_weights_and_resume_is_exact(tmp_path, body_model, generator):
    a = _train(tmp_path / "a", 4, generator, body_model)
    b = _train(tmp_path / "b", 4, generator, body_model)
    # an interrupted run: 2 steps, then a new process picks up from the checkpoint
    c1 = _train(tmp_path / "c", 4, generator, body_model, max_seconds=0.0)
    assert c1.step == 1 and not (tmp_path / "c" / "weights.pt").exists()
    c = _train(tmp_path / "c", 4, generator, body_model)
    sa, sb, sc = (t.flow.state_dict() for t in (a, b, c))
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
        assert torch.equal(sa[k], sc[k]), k
    flow = load_weights(tmp_path / "a" / "weights.pt")
    f = torch.randn(2, FEATURE_DIM)
    assert torch.allclose(flow.mode(f), a.flow.eval().mode(f), atol=1e-2)  # weights stored as float16


def test_the_mask_features():
    from pipeline.estimation.flow import features, mask_cell_centres, mask_cells

    c = mask_cell_centres(640, 480, (16, 12))
    assert c.shape == (192, 2) and c[0].tolist() == [19.5, 19.5] and c[-1].tolist() == [619.5, 459.5]
    m = np.zeros((480, 640), bool)
    m[:, :320] = True  # the left half
    cells = mask_cells(m, (16, 12)).reshape(12, 16)
    assert cells[:, :8].all() and not cells[:, 8:].any()
    assert not mask_cells(None, (16, 12)).any()
    B = 3
    f = features(torch.zeros(B, 17, 2), torch.zeros(B, 17, dtype=torch.bool), torch.zeros(B, 17), torch.ones(B),
                 torch.zeros(B), torch.zeros(B), torch.ones(B, 192))
    cfg = FlowConfig(transforms=2, hidden=(32,), context=16, context_hidden=32, mask_grid=[16, 12])
    assert cfg.mask_grid == (16, 12) and cfg.feature_dim == f.shape[1] == FEATURE_DIM + 192
    flow = ConditionalFlow(cfg)
    assert flow.log_prob(torch.zeros(B, TARGET_DIM), f).shape == (B,)
    with pytest.raises(ValueError, match="mask_grid"):
        FlowConfig(mask_grid=(0, 12))
