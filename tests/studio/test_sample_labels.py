"""The labels of one generated sample (``studio.generate.worker``, ``coco``, ``labels``) against values
computed here, independently, from the sample's own files: the truncation ratio from the body
re-posed from gt.npz and projected by hand, the occlusion ratio from instance.png and a ray cast of
the person alone, the COCO keypoints and box from the flags and the mask, and every array of
labels.npz from its source.

One sample, made in this process (Workbench, 96 x 72, a side table between the robot and the
person: about 10 s); its truncation and occlusion are both well inside (0, 1).
"""
from __future__ import annotations

import io
import json

import cv2
import numpy as np
import pytest
import torch

from pipeline.body import skeleton
from pipeline.body.model import BodyParams

CONFIG = {"scenes": {"standing": 1.0}, "camera": {"image_size": [96, 72]},
          "sensors": {"render": {"engine": "workbench"}},
          "occluders": {"furniture": {"probability": 1.0}, "arm": {"probability": 0.0},
                        "blanket": {"probability": 0.0}}}


@pytest.fixture(scope="module")
def sample(body_model):
    from studio.generate.config import parse_config
    from studio.generate.tasks import SampleTask
    from studio.generate.worker import make_sample

    res = make_sample(SampleTask(parse_config(CONFIG), 0, 0))
    assert res.ok, res.failure
    f = res.files
    with np.load(io.BytesIO(f["gt.npz"]), allow_pickle=False) as z:
        gt = {k: z[k] for k in z.files}
    inst = cv2.imdecode(np.frombuffer(f["instance.png"], np.uint8), cv2.IMREAD_UNCHANGED)
    return {"gt": gt, "labels": json.loads(f["labels.json"]), "coco": json.loads(f["coco.json"]), "instance": inst}


def _world_vertices(body_model, gt) -> np.ndarray:
    """The body re-posed from gt.npz: Anny in its own frame, then world_from_body."""
    local = BodyParams(torch.as_tensor(gt["pose"])[None], torch.zeros(1, 3), torch.zeros(1, 3),
                       torch.as_tensor(gt["phenotype"])[None])
    with torch.no_grad():
        v = body_model(local).vertices[0].double().numpy()
    return v @ gt["world_from_body_rotation"].T + gt["body_translation"]


def _project(gt, points):
    """Pixel coordinates (pixel centres at integers) and depth, by hand from K and camera_from_world."""
    T = gt["camera_from_world"]
    c = points @ T[:3, :3].T + T[:3, 3]
    K = gt["K"]
    return np.c_[K[0, 0] * c[:, 0] / c[:, 2] + K[0, 2], K[1, 1] * c[:, 1] / c[:, 2] + K[1, 2]], c[:, 2]


def test_truncation_is_the_share_of_body_vertices_outside_the_image(sample, body_model):
    gt, lab = sample["gt"], sample["labels"]
    h, w = sample["instance"].shape
    uv, z = _project(gt, _world_vertices(body_model, gt))
    inside = (z > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < h - 0.5)
    expected = 1.0 - inside.mean()
    assert 0.1 < expected < 0.9
    assert lab["truncation"] == pytest.approx(expected, abs=2.0 / len(z))
    assert float(gt["truncation"]) == lab["truncation"]
    assert sample["coco"]["annotation"]["truncation"] == pytest.approx(expected, abs=2.0 / len(z))


def test_occlusion_is_the_share_of_the_amodal_person_hidden_by_other_things(sample, body_model):
    from pipeline.visibility.raycast import RayCaster

    gt, lab = sample["gt"], sample["labels"]
    h, w = sample["instance"].shape
    visible = sample["instance"] == 1
    # the amodal person: every pixel centre's ray against the person alone
    K, Twc = gt["K"], gt["world_from_camera"]
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    hits = RayCaster([(_world_vertices(body_model, gt), body_model.faces)]).cast(Twc[:3, 3], d_cam @ Twc[:3, :3].T)
    amodal = hits.hit.reshape(h, w)
    assert not (visible & ~amodal).any()  # a visible person pixel is a person pixel without occluders
    assert abs(int(amodal.sum()) - lab["amodal_pixels"]) <= 2 and int(visible.sum()) == lab["visible_pixels"]
    expected = 1.0 - visible.sum() / amodal.sum()
    assert 0.1 < expected < 0.9  # the side table hides part of the person
    assert lab["occlusion"] == pytest.approx(expected, abs=3.0 / amodal.sum())
    assert float(gt["occlusion"]) == lab["occlusion"]
    assert sample["coco"]["annotation"]["occlusion"] == pytest.approx(expected, abs=3.0 / amodal.sum())
    # what hides it is the table (furniture), seen where the person would be
    assert (sample["instance"][amodal & ~visible] == 4).mean() > 0.9
    assert lab["occluders"]["side_table"]


def test_joint_and_keypoint_labels_follow_the_projection_and_the_flags(sample):
    gt, lab = sample["gt"], sample["labels"]
    h, w = sample["instance"].shape
    for kind, names in (("joints", skeleton.EVAL_JOINT_NAMES), ("keypoints", skeleton.COCO_KEYPOINT_NAMES)):
        uv, z = _project(gt, gt[f"{kind}3d"])
        np.testing.assert_allclose(gt[f"{kind}2d"], uv, atol=1e-6)
        inside = (z > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < h - 0.5)
        np.testing.assert_array_equal(gt[f"{kind}_in_frame"], inside)
        cam = gt[f"{kind}3d"] @ gt["camera_from_world"][:3, :3].T + gt["camera_from_world"][:3, 3]
        np.testing.assert_allclose(gt[f"{kind}3d_cam"], cam, atol=1e-9)
        for i, n in enumerate(names):
            e = lab[kind][n]
            assert e["in_frame"] == bool(inside[i]) and e["occluded"] == bool(gt[f"{kind}_occluded"][i])
            assert e["visible"] == (e["in_frame"] and not e["occluded"])
    assert gt["joints_in_frame"].any() and not gt["joints_in_frame"].all()  # a truncated view
    np.testing.assert_allclose(gt["camera_from_world"] @ gt["world_from_camera"], np.eye(4), atol=1e-12)


def test_coco_annotation_from_the_flags_and_the_mask(sample):
    gt, ann = sample["gt"], sample["coco"]["annotation"]
    visible = sample["instance"] == 1
    inf, occ = gt["keypoints_in_frame"], gt["keypoints_occluded"]
    expected_v = [0 if not i else (1 if o else 2) for i, o in zip(inf, occ)]
    kps = np.asarray(ann["keypoints"], dtype=np.float64).reshape(17, 3)
    assert kps[:, 2].astype(int).tolist() == expected_v == gt["keypoints_vis"].tolist()
    assert 0 < expected_v.count(2) < 17
    np.testing.assert_allclose(kps[inf, :2], gt["keypoints2d"][inf], atol=1e-3)
    assert np.all(kps[~inf, :2] == 0)
    assert ann["num_keypoints"] == int(inf.sum())
    rows, cols = np.nonzero(visible)
    box = [cols.min(), rows.min(), cols.max() - cols.min() + 1, rows.max() - rows.min() + 1]
    assert ann["bbox"] == pytest.approx([float(x) for x in box]) and ann["area"] == float(visible.sum())
    assert ann["image_id"] == ann["id"] == 1 and ann["category_id"] == 1


def test_labels_npz_arrays_come_from_their_sources(sample):
    from studio.generate import labels

    gt, frag = sample["gt"], sample["coco"]
    row = {"index": 0, "imgname": "samples/000000/rgb.png", "coco": frag, "annotation": frag["annotation"], "gt": gt}
    out = labels.build_labels([row])
    assert out["imgname"].tolist() == ["samples/000000/rgb.png"] and out["index"].tolist() == [0]
    np.testing.assert_array_equal(out["cam_int"][0], gt["K"])
    np.testing.assert_allclose(out["cam_ext"][0] @ out["world_from_camera"][0], np.eye(4), atol=1e-12)
    j_cam = out["joints3d"][0] @ out["cam_ext"][0][:3, :3].T + out["cam_ext"][0][:3, 3]
    np.testing.assert_allclose(out["joints3d_cam"][0], j_cam, atol=1e-9)
    K = out["cam_int"][0]
    np.testing.assert_allclose(out["joints2d"][0], (j_cam[:, :2] / j_cam[:, 2:]) * [K[0, 0], K[1, 1]] + K[:2, 2], atol=1e-6)
    for kind in ("joints", "keypoints"):
        np.testing.assert_array_equal(out[f"{kind}_in_frame"][0], gt[f"{kind}_in_frame"])
        np.testing.assert_array_equal(out[f"{kind}_occluded"][0], gt[f"{kind}_occluded"])
    np.testing.assert_array_equal(out["keypoints_vis"][0], gt["keypoints_vis"])
    np.testing.assert_array_equal(out["shape"][0], gt["phenotype"])
    np.testing.assert_array_equal(out["pose"][0], gt["pose"])
    assert out["truncation"][0] == gt["truncation"] and out["occlusion"][0] == gt["occlusion"]
    assert out["truncation"][0] != out["occlusion"][0]
    assert out["bbox"][0].tolist() == frag["annotation"]["bbox"] and out["area"][0] == frag["annotation"]["area"]
    assert out["side_table"].tolist() == [True] and out["blanket"].tolist() == [False]
    assert out["arm_raised"].tolist() == [False]
    assert out["joint_names"].tolist() == skeleton.EVAL_JOINT_NAMES
    assert out["keypoint_names"].tolist() == skeleton.COCO_KEYPOINT_NAMES


def test_coco_visibility_codes():
    from studio.generate import coco

    inf = np.array([True, True, False, False])
    occ = np.array([False, True, False, True])
    assert coco.visibility(inf, occ).tolist() == [2, 1, 0, 0]
