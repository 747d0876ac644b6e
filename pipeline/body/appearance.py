"""Clothing regions of the body surface: which albedo (skin, top, bottom, shoes, hair) each face wears.

Derived from the body-part segmentation, plus a hair cap on the head computed in the body frame.
"""
from __future__ import annotations

import numpy as np

from pipeline.body import skeleton

REGIONS: list[str] = ["skin", "top", "bottom", "shoes", "hair", "waist", "sleeve"]
# "waist" and "sleeve" faces straddle a clothing edge: the renderer picks top/bottom (waist) or
# top/skin (sleeve) per pixel from the sign of a per-vertex field (see clothing_fields), so the
# edge is a smooth curve instead of the triangles' zigzag.
REGION_IDS = {name: i for i, name in enumerate(REGIONS)}

_PART_REGION = {
    "head": "skin", "neck": "skin", "forearm.L": "skin", "forearm.R": "skin", "hand.L": "skin", "hand.R": "skin",
    "torso": "top", "upper_arm.L": "top", "upper_arm.R": "top",
    "pelvis": "bottom", "thigh.L": "bottom", "thigh.R": "bottom", "shin.L": "bottom", "shin.R": "bottom",
    "foot.L": "shoes", "foot.R": "shoes",
}


def face_regions(vertices_body: np.ndarray, faces: np.ndarray, face_parts: np.ndarray, joints_body: dict) -> np.ndarray:
    """(F,) region ids from the REST-pose body (so regions follow any pose).

    vertices_body (V, 3) rest pose in the body frame; joints_body: evaluation joint name -> (3,)
    rest-pose position. Clothing edges are straight cuts (waist plane, sleeve and trouser hems
    across the limb axis), not the jagged part borders.
    """
    part_region = np.zeros(len(skeleton.BODY_PART_NAMES) + 1, dtype=np.int32)
    for name, region in _PART_REGION.items():
        part_region[skeleton.BODY_PART_IDS[name]] = REGION_IDS[region]
    regions = part_region[face_parts]
    centre = vertices_body[faces].mean(1)  # (F, 3)
    P = skeleton.BODY_PART_IDS
    fields = clothing_fields(vertices_body, joints_body)
    torso_like = np.isin(face_parts, [P["torso"], P["pelvis"], P["thigh.L"], P["thigh.R"]])
    f_waist = fields["waist"][faces]  # (F, 3); the fields are linear, so their mean is the centroid's
    regions[torso_like] = np.where(f_waist[torso_like].mean(1) >= 0, REGION_IDS["top"], REGION_IDS["bottom"])
    regions[torso_like & (f_waist.min(1) < 0) & (f_waist.max(1) >= 0)] = REGION_IDS["waist"]
    arm = np.isin(face_parts, [P[f"{k}.{s}"] for k in ("upper_arm", "forearm") for s in ("L", "R")])
    f_sleeve = fields["sleeve"][faces]
    regions[arm] = np.where(f_sleeve[arm].mean(1) < 0, REGION_IDS["top"], REGION_IDS["skin"])
    regions[arm & (f_sleeve.min(1) < 0) & (f_sleeve.max(1) >= 0)] = REGION_IDS["sleeve"]
    rel = centre - joints_body["Head"]
    head = face_parts == skeleton.BODY_PART_IDS["head"]
    # crown above the forehead, and the back of the head down to the nape
    hair = head & ((rel[:, 2] > 0.045) | ((rel[:, 1] > 0.02) & (rel[:, 2] > -0.06)))
    regions[hair] = REGION_IDS["hair"]
    return regions


def clothing_fields(vertices_body: np.ndarray, joints_body: dict) -> dict[str, np.ndarray]:
    """Per-vertex signed fields (V,) of the rest-pose body whose zero sets are the clothing edges.

    waist: height above the waist plane [m] (> 0 wears the top, < 0 the bottom);
    sleeve: position along the upper arm past the sleeve hem, in arm lengths (> 0 is skin).
    """
    waist = 0.5 * (joints_body["Pelvis"][2] + joints_body["Spine"][2])
    sleeve = np.full(len(vertices_body), -1.0)
    for side, sign in (("L", 1.0), ("R", -1.0)):
        shoulder, elbow = joints_body[f"{side} Shoulder"], joints_body[f"{side} Elbow"]
        axis = elbow - shoulder
        t = (vertices_body - shoulder) @ axis / (axis @ axis)
        on_side = sign * vertices_body[:, 0] > 0
        sleeve[on_side] = t[on_side] - 0.8
    return {"waist": vertices_body[:, 2] - waist, "sleeve": sleeve}
