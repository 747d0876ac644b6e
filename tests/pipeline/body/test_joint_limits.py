"""Joint limits file and JointLimits checks."""
import math
import pathlib

import numpy as np
import pytest
import torch
import yaml

from pipeline.body import skeleton
from pipeline.body.joint_limits import JointLimits, clamp, load_joint_limits, within
from pipeline.paths import JOINT_LIMITS_PATH


@pytest.fixture(scope="module")
def limits() -> JointLimits:
    return load_joint_limits()


def _j(name: str) -> int:
    return skeleton.POSE_JOINT_NAMES.index(name)


def test_loads_all_joints_in_order(limits):
    assert limits.joint_names == tuple(skeleton.POSE_JOINT_NAMES)
    assert limits.lower.shape == limits.upper.shape == (19, 3)
    assert (limits.lower <= 0).all() and (limits.upper >= 0).all()  # zero pose inside
    assert (limits.upper > limits.lower).all()
    assert within(torch.zeros(19, 3))


def test_left_right_mirrored(limits):
    # mirror (x, y, z) -> (x, -y, -z): x equal, y/z intervals negated and swapped
    for name in skeleton.POSE_JOINT_NAMES:
        if not name.endswith(".L"):
            continue
        l, r = _j(name), _j(name[:-2] + ".R")
        torch.testing.assert_close(limits.lower[l, 0], limits.lower[r, 0])
        torch.testing.assert_close(limits.upper[l, 0], limits.upper[r, 0])
        torch.testing.assert_close(limits.lower[l, 1:], -limits.upper[r, 1:])
        torch.testing.assert_close(limits.upper[l, 1:], -limits.lower[r, 1:])


def test_anatomical_ranges(limits):
    deg = lambda t: float(t) * 180 / math.pi  # noqa: E731
    for side in "LR":
        k, h, e = _j(f"knee.{side}"), _j(f"hip.{side}"), _j(f"elbow.{side}")
        assert 140 <= deg(limits.upper[k, 0]) <= 160 and -10 <= deg(limits.lower[k, 0]) <= 0  # knee flexion
        assert -135 <= deg(limits.lower[h, 0]) <= -115  # hip flexion
        assert -90 <= deg(limits.lower[e, 0]) <= -60  # elbow flexion component
    for name in ("spine_lower", "spine_mid", "spine_upper", "neck", "head"):
        assert (limits.range[_j(name)] <= math.radians(90)).all()


def test_clamp_is_differentiable_and_within(limits):
    pose = (torch.randn(5, 19, 3, generator=torch.Generator().manual_seed(0)) * 2).requires_grad_(True)
    out = limits.clamp(pose)
    assert limits.within(out) and not limits.within(pose)
    out.sum().backward()
    inside = (pose > limits.lower.float()) & (pose < limits.upper.float())
    assert torch.equal(pose.grad, inside.float())
    np_out = clamp(pose.detach().numpy())
    assert isinstance(np_out, np.ndarray) and np.allclose(np_out, out.detach().numpy())


def test_violations_and_within(limits):
    pose = torch.zeros(19, 3, dtype=torch.float64)
    pose[_j("knee.L"), 0] = math.radians(170)
    pose[_j("elbow.R"), 0] = math.radians(-100)
    v = limits.violations(pose)
    assert [(x.joint, x.axis) for x in v] == [("elbow.R", "x"), ("knee.L", "x")]
    assert "knee.L.x = 170.00 deg" in str(v[1])
    assert not limits.within(pose)
    assert limits.within(pose, tol=math.radians(31))
    batch = torch.zeros(3, 19, 3)
    batch[1] = pose.float()
    assert limits.within_mask(batch).tolist() == [True, False, True]
    assert limits.violations(batch)[0].batch == (1,)
    with pytest.raises(ValueError, match="shape"):
        limits.within(torch.zeros(18, 3))


def _write(tmp_path: pathlib.Path, mutate) -> pathlib.Path:
    data = yaml.safe_load(JOINT_LIMITS_PATH.read_text())
    mutate(data["joints"])
    p = tmp_path / "limits.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


@pytest.mark.parametrize(
    "mutate, pattern",
    [
        (lambda j: j.update(elbow_L={"x": [0, 1], "y": [0, 1], "z": [0, 1]}), r"joints\.elbow_L: unknown joint 'elbow_L'"),
        (lambda j: j.pop("knee.R"), r"joints\.knee\.R: joint missing"),
        (lambda j: j["knee.L"].pop("z"), r"joints\.knee\.L\.z: axis missing"),
        (lambda j: j["hip.L"].update(x=[30, -125]), r"joints\.hip\.L\.x: min > max in \[30, -125\]"),
        (lambda j: j["neck"].update(y=["a", 25]), r"joints\.neck\.y: .*finite numbers, got \['a', 25\]"),
        (lambda j: j["neck"].update(y=[-25]), r"joints\.neck\.y: expected \[min, max\].*got \[-25\]"),
        (lambda j: j["head"].update(z=[5, 40]), r"joints\.head\.z: the zero .*\[5, 40\]"),
        (lambda j: j["head"].update(w=[0, 1]), r"joints\.head\.w: unknown axis"),
    ],
)
def test_bad_files_give_clear_errors(tmp_path, mutate, pattern):
    p = _write(tmp_path, mutate)
    with pytest.raises(ValueError, match=pattern) as e:
        load_joint_limits(p)
    assert str(p) in str(e.value)


def test_unparsable_and_duplicate_keys(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("joints: [unclosed\n")
    with pytest.raises(ValueError, match=r"bad\.yaml: invalid YAML"):
        load_joint_limits(p)
    p.write_text("joints:\n  neck: {x: [0, 1], y: [0, 1], z: [0, 1]}\n  neck: {x: [0, 1], y: [0, 1], z: [0, 1]}\n")
    with pytest.raises(ValueError, match="duplicate key 'neck'"):
        load_joint_limits(p)
    with pytest.raises(ValueError, match="cannot read"):
        load_joint_limits(tmp_path / "missing.yaml")
