"""Object occluders (``occluders:`` boxes in a scene) and the far suite's cases built on them."""
import numpy as np
import pytest

from pipeline.evaluation.cases import FAR_DISTANCE_M, FAR_KINDS, far_case
from pipeline.scene.resolve import occluder_box, resolve_scene
from pipeline.scene.spec import SpecError, load_scene, parse_scene, to_dict


@pytest.fixture(scope="module")
def model():
    from pipeline.body.model import BodyModel

    return BodyModel()


def _standing(**occ):
    d = to_dict(load_scene("standing"))
    d["occluders"] = [{"name": "box", **occ}]
    return d


def test_a_box_stands_on_the_floor_between_person_and_camera_and_is_mapped_furniture(model):
    d = _standing(azimuth_deg=0.0, distance_m=0.8, lateral_m=0.1, size=[1.0, 0.4, 0.9])
    d["views"] = [{"name": "front", "azimuth_deg": 0.0, "distance_m": 2.0, "height_m": 1.1, "look_at": "Pelvis"}]
    r = resolve_scene(parse_scene(d), model)
    (box,) = [m for m in r.meshes if m.name == "occluder_box"]
    assert box.kind == "furniture" and box.vertices[:, 2].min() == pytest.approx(0.0) and box.vertices[:, 2].max() == pytest.approx(0.9)
    root = r.placement.translation
    centre = box.vertices.mean(0)
    eye = r.cameras["front"].world_from_camera[:3, 3]
    # on the camera's side of the person, 0.8 m out (+0.1 m to the side), its width across that line
    radial = (eye[:2] - root[:2]) / np.linalg.norm(eye[:2] - root[:2])
    assert np.dot(centre[:2] - root[:2], radial) == pytest.approx(0.8, abs=1e-6)
    assert abs(np.cross(radial, centre[:2] - root[:2])) == pytest.approx(0.1, abs=1e-6)
    spans = np.ptp(box.vertices[:, :2] @ np.stack([radial, [-radial[1], radial[0]]], 1), axis=0)
    assert spans == pytest.approx([0.4, 1.0], abs=1e-6)


def test_a_box_that_overlaps_the_person_or_repeats_a_name_is_refused(model):
    with pytest.raises(SpecError, match=r"occluders\[0\]: the box overlaps the person"):
        resolve_scene(parse_scene(_standing(distance_m=0.05)), model)
    d = _standing(distance_m=1.0)
    d["occluders"].append({"name": "box", "distance_m": 1.5})
    with pytest.raises(SpecError, match=r"occluders\[1\].name: duplicate occluder name"):
        resolve_scene(parse_scene(d), model)
    with pytest.raises(SpecError, match=r"occluders\[0\].size"):
        parse_scene(_standing(size=[1.0, -0.4, 0.9]))


@pytest.mark.parametrize("index", range(10))
def test_far_cases_see_the_whole_body_from_far_with_their_occluder(index, model):
    case = far_case(index)
    assert (case.group, case.occluder) == FAR_KINDS[index]
    view = case.spec.views[0]
    assert FAR_DISTANCE_M[0] <= view.distance_m <= FAR_DISTANCE_M[1]
    r = resolve_scene(case.spec, model)
    uv, z = r.cameras["image"].project(r.body.joints[0].double().numpy())
    w, h = case.spec.camera.image_size
    assert (z > 0).all() and ((uv >= 0) & (uv < [w, h])).all(), "a joint out of frame"
    boxes = [m for m in r.meshes if m.name.startswith("occluder_")]
    assert len(boxes) == (1 if case.occluder == "box" else 0)
    assert far_case(index).spec == case.spec  # a pure function of (index, seed)
