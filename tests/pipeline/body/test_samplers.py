"""Random poses and phenotypes."""
import numpy as np
import pytest
import torch

from pipeline.body import samplers
from pipeline.body.joint_limits import load_joint_limits
from pipeline.body.pose_library import load_pose_library


@pytest.mark.parametrize("group", [None, "standing", "sitting", "lying"])
def test_pose_samples_within_limits(group):
    limits = load_joint_limits()
    poses, bases = samplers.sample_pose(torch.Generator().manual_seed(0), group, 64, return_base=True)
    assert poses.shape == (64, 19, 3) and poses.dtype == torch.float32
    assert limits.within(poses, tol=1e-5)
    if group is not None:
        assert all(b.startswith(group + "/") for b in bases)
    # near their library pose, not uniform over the box
    lib = load_pose_library()
    base = torch.stack([lib[b].angles for b in bases])
    assert (poses - base).abs().mean() < 0.1 * limits.range.float().mean()
    assert (poses - base).abs().max() > 0


def test_pose_samples_deterministic():
    a = samplers.sample_pose(torch.Generator().manual_seed(7), "sitting", 16)
    b = samplers.sample_pose(torch.Generator().manual_seed(7), "sitting", 16)
    c = samplers.sample_pose(torch.Generator().manual_seed(8), "sitting", 16)
    assert torch.equal(a, b) and not torch.equal(a, c)
    n1 = samplers.sample_pose(np.random.default_rng(3), "standing", 8)
    n2 = samplers.sample_pose(np.random.default_rng(3), "standing", 8)
    assert torch.equal(n1, n2)
    assert torch.equal(samplers.sample_pose(5, None, 4), samplers.sample_pose(5, None, 4))
    with pytest.raises(ValueError, match="unknown pose group"):
        samplers.sample_pose(0, "kneeling", 1)


def test_noise_scale():
    limits = load_joint_limits()
    s = samplers.noise_scale(limits, 0.15)
    torch.testing.assert_close(s, 0.15 * limits.range)
    d = samplers.noise_scale(limits, {"hip": 0.0})
    assert (d[limits.joint_names.index("hip.L")] == 0).all()
    assert (d[limits.joint_names.index("elbow.L")] > 0).all()


def test_years_to_anny_age():
    a = samplers.years_to_anny_age(torch.tensor([18.0, 64.0, 110.0]))
    torch.testing.assert_close(a, torch.tensor([0.77, 0.83, 1.0], dtype=torch.float64))


def test_measure_body_neutral(body_model):
    h, m = samplers.measure_body([0.5] * 6, body_model)
    assert h.shape == () and 1.5 < float(h) < 1.8 and 40 < float(m) < 80
    hb, mb = samplers.measure_body(torch.tensor([[0.5] * 6, [0.5, 0.8, 0.5, 0.9, 0.9, 0.5]]), body_model)
    assert hb.shape == (2,) and hb[1] > hb[0] and mb[1] > mb[0]


def test_phenotypes_in_paper_ranges(body_model):
    ph, h, m = samplers.sample_phenotype(
        torch.Generator().manual_seed(0), 12, model=body_model, batch_size=128, return_measurements=True
    )
    assert ph.shape == (12, 6) and ph.dtype == torch.float32
    assert ((ph >= 0) & (ph <= 1)).all()
    assert ((h >= 1.63) & (h <= 1.87)).all() and ((m >= 60) & (m <= 110)).all()
    assert (ph[:, 1] >= 0.77 - 1e-6).all()  # adults (age >= 18 years)
    h2, m2 = samplers.measure_body(ph, body_model)  # the returned values are the body's
    torch.testing.assert_close(h2, h, atol=1e-4, rtol=0)
    torch.testing.assert_close(m2, m, atol=0.05, rtol=0)
    again = samplers.sample_phenotype(torch.Generator().manual_seed(0), 12, model=body_model, batch_size=128)
    assert torch.equal(ph, again)


def test_wider_ranges(body_model):
    ph, h, m = samplers.sample_phenotype(
        np.random.default_rng(1), 24, (1.45, 2.05), (40.0, 140.0), model=body_model, batch_size=128,
        return_measurements=True,
    )
    assert ((h >= 1.45) & (h <= 2.05)).all() and ((m >= 40) & (m <= 140)).all()
    outside = (h < 1.63) | (h > 1.87) | (m < 60) | (m > 110)
    assert outside.any()


def test_impossible_range_raises(body_model):
    with pytest.raises(RuntimeError, match="accepted after"):
        samplers.sample_phenotype(0, 1, (2.6, 2.7), model=body_model, batch_size=64, max_candidates=128)


def test_measuring_in_chunks_returns_what_measuring_the_whole_batch_does(body_model, monkeypatch):
    """``MEASURE_CHUNK`` is a speed setting: the first accepted candidates in draw order and the
    generator's state afterwards do not depend on it."""
    from pipeline.body import samplers

    out = {}
    for chunk in (256, 16):
        monkeypatch.setattr(samplers, "MEASURE_CHUNK", chunk)
        rng = np.random.default_rng(11)
        ph, h, m = samplers.sample_phenotype(rng, 2, model=body_model, return_measurements=True)
        out[chunk] = (ph, h, m, rng.random())
    for a, b in zip(out[256][:3], out[16][:3]):
        assert torch.equal(a, b)
    assert out[256][3] == out[16][3]
