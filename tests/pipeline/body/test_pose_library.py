"""The pose library files: counts, limits, loader errors."""
import pathlib

import pytest
import torch

from pipeline.body import pose_library as pl
from pipeline.body import skeleton
from pipeline.body.joint_limits import load_joint_limits
from pipeline.paths import POSES_DIR


@pytest.fixture(scope="module")
def library():
    return pl.load_pose_library()


def test_counts_and_keys(library):
    by_group = {g: [k for k, e in library.items() if e.group == g] for g in pl.GROUPS}
    assert len(by_group["standing"]) >= 8
    assert len(by_group["sitting"]) >= 8
    assert len(by_group["lying"]) >= 3
    for key, e in library.items():
        assert key == f"{e.group}/{e.name}" == e.key
        assert e.support == pl.SUPPORT_OF_GROUP[e.group]
        assert e.description
        assert e.angles.shape == (skeleton.NUM_POSE_JOINTS, 3) and e.angles.dtype == torch.float32
    assert "standing/neutral" in library and "sitting/upright" in library and "lying/supine" in library


def test_all_poses_within_limits_and_distinct(library):
    limits = load_joint_limits()
    for key, e in library.items():
        assert limits.within(e.angles, tol=1e-5), (key, [str(v) for v in limits.violations(e.angles)])
    angles = torch.stack([e.angles for e in library.values()])
    assert torch.unique(angles.flatten(1), dim=0).shape[0] == len(library)


def test_sitting_poses_sit(library):
    # thighs forward (hips flexed ~70-120 deg) and knees bent in every chair pose
    h = [skeleton.POSE_JOINT_NAMES.index(n) for n in ("hip.L", "hip.R")]
    k = [skeleton.POSE_JOINT_NAMES.index(n) for n in ("knee.L", "knee.R")]
    for key, e in library.items():
        if e.group == "sitting":
            assert ((e.angles[h, 0].rad2deg() < -70) & (e.angles[h, 0].rad2deg() > -120)).all(), key
            assert (e.angles[k, 0].rad2deg() > 45).all(), key
        if e.group == "standing" and e.name == "neutral":
            assert e.angles[h + k].abs().max() == 0


def test_get_pose(library):
    e = pl.get_pose("standing/neutral")
    assert e.key == "standing/neutral"
    e.angles.zero_()  # a copy: the library is untouched
    assert pl.get_pose("standing/neutral").angles.abs().sum() > 0
    assert pl.get_pose("supine").key == "lying/supine"  # unique bare name
    with pytest.raises(KeyError, match="ambiguous"):
        pl.get_pose("arms_crossed")  # standing and sitting
    with pytest.raises(pl.PoseNotFoundError, match="close names: standing/neutral") as err:
        pl.get_pose("standing/nuetral")
    assert "standing/nuetral" in str(err.value)
    assert set(pl.pose_names("lying")) == {k for k in library if k.startswith("lying/")}


def _write(tmp_path: pathlib.Path, text: str) -> pathlib.Path:
    p = tmp_path / "poses.yaml"
    p.write_text(text)
    return p


GOOD = """group: standing
support: floor
poses:
  a:
    description: "x"
    joints:
      knee.L: {value}
"""


@pytest.mark.parametrize(
    "text, pattern",
    [
        (GOOD.format(value="[10, 0, 0]").replace("knee.L", "knee_L"), r"poses\.a\.joints\.knee_L: unknown joint 'knee_L'; did you mean knee\.L"),
        (GOOD.format(value="[10, 0]"), r"poses\.a\.joints\.knee\.L: expected \[x, y, z\].*got \[10, 0\]"),
        (GOOD.format(value="[10, bent, 0]"), r"poses\.a\.joints\.knee\.L: angles must be finite numbers, got \[10, 'bent', 0\]"),
        (GOOD.format(value="[170, 0, 0]"), r"poses\.a\.joints\.knee\.L: x = 170 deg is outside the joint limits \[-5, 150\]"),
        (GOOD.format(value="[10, 0, 0]").replace("group: standing", "group: kneeling"), r"group: unknown value 'kneeling'"),
        (GOOD.format(value="[10, 0, 0]").replace("support: floor", "support: sofa"), r"support: unknown value 'sofa'"),
        (GOOD.format(value="[10, 0, 0]").replace("    joints:", "    joint:"), r"poses\.a\.joint: unknown key"),
        (GOOD.format(value="[10, 0, 0]").replace("poses:\n", "").replace("  a:", "a:"), r"unknown top-level key|poses: missing"),
        (GOOD.format(value="[10, 0, 0]") + "      knee.L: [20, 0, 0]\n", r"duplicate key 'knee\.L'"),
    ],
)
def test_bad_files_give_clear_errors(tmp_path, text, pattern):
    p = _write(tmp_path, text)
    with pytest.raises(ValueError, match=pattern) as e:
        pl.load_pose_library(tmp_path)
    assert str(p) in str(e.value)


def test_good_tmp_file_and_duplicates_across_files(tmp_path):
    _write(tmp_path, GOOD.format(value="[10, 0, 0]"))
    lib = pl.load_pose_library(tmp_path)
    assert list(lib) == ["standing/a"]
    assert lib["standing/a"].joints_deg() == {"knee.L": (10.0, 0.0, 0.0)}
    (tmp_path / "more.yaml").write_text(GOOD.format(value="[20, 0, 0]"))
    with pytest.raises(ValueError, match=r"pose 'standing/a' is also defined in"):
        pl.load_pose_library(tmp_path)
    with pytest.raises(ValueError, match="does not exist"):
        pl.load_pose_library(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match=r"no \*\.yaml pose files"):
        pl.load_pose_library(tmp_path / "empty")


def test_default_dir_is_the_repo_assets():
    assert POSES_DIR == pathlib.Path(pl.__file__).resolve().parents[2] / "blend_assets" / "poses"
    assert {p.stem for p in POSES_DIR.glob("*.yaml")} >= {"standing", "sitting", "lying"}
