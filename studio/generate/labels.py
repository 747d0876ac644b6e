"""``DIR/labels.npz``: every sample's labels as stacked arrays, BEDLAM/AGORA style (numpy only).

One row per complete sample, in sample-index order; N rows. Strings are fixed-width unicode
(``numpy.load`` needs no pickles). Shapes and units (frames: docs/conventions.md):

=====================  ===========  ==============================================================
imgname                (N,) str     ``samples/<index>/rgb.png``, relative to DIR
index                  (N,) int64   sample index (the COCO image id is index + 1)
preset / support       (N,) str     scene preset; floor | chair | bed
pose                   (N, 19, 3)   float32 rad, Anny local-ref Euler angles (``pose_joint_names``)
global_orient          (N, 3)       float32 axis-angle of world_from_body
transl                 (N, 3)       float32 m, body root in the world
shape                  (N, 6)       float32 Anny phenotype in [0, 1] (``phenotype_names``)
cam_int                (N, 3, 3)    float64 K [px]
cam_ext                (N, 4, 4)    float64 camera_from_world (world -> OpenCV camera), m
world_from_camera      (N, 4, 4)    float64 its inverse
joints3d / joints3d_cam (N, 17, 3)  float64 m, evaluation joints (``joint_names``), world / camera
joints2d               (N, 17, 2)   float64 px, pixel centres at integer coordinates
joints_in_frame / joints_occluded (N, 17) bool
keypoints3d / keypoints3d_cam / keypoints2d / keypoints_in_frame / keypoints_occluded: the same
                       for the 17 COCO keypoints (``keypoint_names``)
keypoints_vis          (N, 17) uint8 COCO visibility 0 / 1 / 2 (as in the COCO file)
truncation / occlusion (N,) float64  ratios in [0, 1] (studio.generate.worker)
bbox                   (N, 4)       float64 COCO [x, y, w, h] of the visible mask; area (N,)
blanket / side_table / arm_raised  (N,) bool occluders present
=====================  ===========  ==============================================================
"""
from __future__ import annotations

import numpy as np

from pipeline.body import skeleton
from pipeline.body.model import PHENOTYPE_NAMES

PER_SAMPLE = {  # labels.npz key -> gt.npz key
    "pose": "pose", "global_orient": "global_orient", "transl": "transl", "shape": "phenotype",
    "cam_int": "K", "cam_ext": "camera_from_world", "world_from_camera": "world_from_camera",
    "joints3d": "joints3d", "joints3d_cam": "joints3d_cam", "joints2d": "joints2d",
    "joints_in_frame": "joints_in_frame", "joints_occluded": "joints_occluded",
    "keypoints3d": "keypoints3d", "keypoints3d_cam": "keypoints3d_cam", "keypoints2d": "keypoints2d",
    "keypoints_in_frame": "keypoints_in_frame", "keypoints_occluded": "keypoints_occluded",
    "keypoints_vis": "keypoints_vis", "truncation": "truncation", "occlusion": "occlusion",
}
_EMPTY = {  # shapes and dtypes of one row, for an empty dataset
    "pose": ((19, 3), np.float32), "global_orient": ((3,), np.float32), "transl": ((3,), np.float32),
    "shape": ((6,), np.float32), "cam_int": ((3, 3), np.float64), "cam_ext": ((4, 4), np.float64),
    "world_from_camera": ((4, 4), np.float64), "joints3d": ((17, 3), np.float64),
    "joints3d_cam": ((17, 3), np.float64), "joints2d": ((17, 2), np.float64), "joints_in_frame": ((17,), bool),
    "joints_occluded": ((17,), bool), "keypoints3d": ((17, 3), np.float64), "keypoints3d_cam": ((17, 3), np.float64),
    "keypoints2d": ((17, 2), np.float64), "keypoints_in_frame": ((17,), bool), "keypoints_occluded": ((17,), bool),
    "keypoints_vis": ((17,), np.uint8), "truncation": ((), np.float64), "occlusion": ((), np.float64),
}


def build_labels(rows: list[dict]) -> dict[str, np.ndarray]:
    """The arrays of labels.npz from per-sample rows sorted by index; each row holds ``index``,
    ``imgname``, ``gt`` (the sample's gt.npz arrays) and ``annotation`` (its COCO annotation)."""
    out: dict[str, np.ndarray] = {
        "imgname": np.array([r["imgname"] for r in rows], dtype="<U64"),
        "index": np.array([r["index"] for r in rows], dtype=np.int64),
        "preset": np.array([r["annotation"]["preset"] for r in rows], dtype="<U32"),
        "support": np.array([r["annotation"]["support"] for r in rows], dtype="<U8"),
    }
    for key, src in PER_SAMPLE.items():
        shape, dtype = _EMPTY[key]
        out[key] = np.stack([np.asarray(r["gt"][src], dtype=dtype) for r in rows]) if rows else np.zeros((0, *shape), dtype)
    out["bbox"] = np.array([r["annotation"]["bbox"] for r in rows], dtype=np.float64).reshape(-1, 4)
    out["area"] = np.array([r["annotation"]["area"] for r in rows], dtype=np.float64)
    for key, occ in (("blanket", "blanket"), ("side_table", "side_table"), ("arm_raised", "robot_arm_raised")):
        out[key] = np.array([bool(r["annotation"]["occluders"][occ]) for r in rows], dtype=bool)
    out["joint_names"] = np.array(skeleton.EVAL_JOINT_NAMES, dtype="<U16")
    out["keypoint_names"] = np.array(skeleton.COCO_KEYPOINT_NAMES, dtype="<U16")
    out["pose_joint_names"] = np.array(skeleton.POSE_JOINT_NAMES, dtype="<U16")
    out["phenotype_names"] = np.array(PHENOTYPE_NAMES, dtype="<U16")
    return out
