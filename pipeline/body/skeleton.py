"""Names of everything skeletal: posable joints, evaluation joints, COCO keypoints, body parts.

All of it is plain data over Anny's 104-bone rig (bone names such as ``upperarm01.L``;
``.L`` is the person's left, which is +X in the body frame, see docs/conventions.md).
"""
from __future__ import annotations

import numpy as np

# Posable joints: friendly name -> Anny bone. Each has 3 Euler angles (x, y, z) [rad] in the
# body-aligned reference axes (Anny's "local-ref" parameterisation). Every other bone of the rig
# (fingers, toes, twist bones, eyes) is held at its rest orientation.
POSE_JOINTS: dict[str, str] = {
    "spine_lower": "spine05",
    "spine_mid": "spine03",
    "spine_upper": "spine01",
    "neck": "neck01",
    "head": "head",
    "clavicle.L": "clavicle.L",
    "clavicle.R": "clavicle.R",
    "shoulder.L": "upperarm01.L",
    "shoulder.R": "upperarm01.R",
    "elbow.L": "lowerarm01.L",
    "elbow.R": "lowerarm01.R",
    "wrist.L": "wrist.L",
    "wrist.R": "wrist.R",
    "hip.L": "upperleg01.L",
    "hip.R": "upperleg01.R",
    "knee.L": "lowerleg01.L",
    "knee.R": "lowerleg01.R",
    "ankle.L": "foot.L",
    "ankle.R": "foot.R",
}
POSE_JOINT_NAMES: list[str] = list(POSE_JOINTS)
NUM_POSE_JOINTS = len(POSE_JOINT_NAMES)

# Evaluation joints: name -> ("head", bone) for a bone's head point, or ("ears", "") for the
# midpoint of the two COCO ear keypoints (the centre of the head). The names include the paper's table columns
# (Head, Pelvis, R/L Wrist, R/L Ankle).
EVAL_JOINTS: dict[str, tuple[str, str]] = {
    "Pelvis": ("head", "root"),
    "L Hip": ("head", "upperleg01.L"),
    "R Hip": ("head", "upperleg01.R"),
    "L Knee": ("head", "lowerleg01.L"),
    "R Knee": ("head", "lowerleg01.R"),
    "L Ankle": ("head", "foot.L"),
    "R Ankle": ("head", "foot.R"),
    "Spine": ("head", "spine03"),
    "Thorax": ("head", "spine01"),
    "Neck": ("head", "neck01"),
    "Head": ("ears", ""),
    "L Shoulder": ("head", "upperarm01.L"),
    "R Shoulder": ("head", "upperarm01.R"),
    "L Elbow": ("head", "lowerarm01.L"),
    "R Elbow": ("head", "lowerarm01.R"),
    "L Wrist": ("head", "wrist.L"),
    "R Wrist": ("head", "wrist.R"),
}
EVAL_JOINT_NAMES: list[str] = list(EVAL_JOINTS)

# The 17 COCO keypoints, in COCO order, as named by Anny's regressor.
COCO_KEYPOINT_NAMES: list[str] = [
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle",
]

# Body parts (ids 1..N; 0 means "not the human" in parts.png). Each part owns the rig bones whose
# skinning weights define it: a vertex belongs to the part with the largest summed weight.
BODY_PARTS: dict[str, tuple[str, ...]] = {
    "head": ("head", "eye.L", "eye.R", "neck03"),
    "neck": ("neck01", "neck02"),
    "torso": ("spine01", "spine02", "spine03", "spine04", "clavicle.L", "clavicle.R"),
    "pelvis": ("root", "spine05", "pelvis.L", "pelvis.R"),
    "upper_arm.L": ("shoulder01.L", "upperarm01.L", "upperarm02.L"),
    "upper_arm.R": ("shoulder01.R", "upperarm01.R", "upperarm02.R"),
    "forearm.L": ("lowerarm01.L", "lowerarm02.L"),
    "forearm.R": ("lowerarm01.R", "lowerarm02.R"),
    "hand.L": ("wrist.L", "finger", "metacarpal"),
    "hand.R": ("wrist.R", "finger", "metacarpal"),
    "thigh.L": ("upperleg01.L", "upperleg02.L"),
    "thigh.R": ("upperleg01.R", "upperleg02.R"),
    "shin.L": ("lowerleg01.L", "lowerleg02.L"),
    "shin.R": ("lowerleg01.R", "lowerleg02.R"),
    "foot.L": ("foot.L", "toe"),
    "foot.R": ("foot.R", "toe"),
}
BODY_PART_NAMES: list[str] = list(BODY_PARTS)
BODY_PART_IDS: dict[str, int] = {name: i + 1 for i, name in enumerate(BODY_PART_NAMES)}


def part_of_bone(bone: str) -> str:
    """The body part a rig bone belongs to (prefix entries such as ``finger`` match by side)."""
    side = bone.rsplit(".", 1)[-1] if "." in bone else None
    for part, bones in BODY_PARTS.items():
        for b in bones:
            if bone == b:
                return part
            if "." not in b and bone.startswith(b) and side is not None and part.endswith("." + side):
                return part
    raise KeyError(f"bone {bone!r} belongs to no body part")


def joints_by_name(joints) -> dict[str, np.ndarray]:
    """{name: (3,) float64 position} of the 17 evaluation joints, from ``joints`` (17, 3): a numpy
    array or a torch tensor (e.g. ``BodyOutput.joints[0]``)."""
    j = joints.detach().cpu().double().numpy() if hasattr(joints, "detach") else np.asarray(joints, dtype=np.float64)
    if j.shape != (len(EVAL_JOINT_NAMES), 3):
        raise ValueError(f"joints_by_name: expected shape ({len(EVAL_JOINT_NAMES)}, 3), got {j.shape}")
    return {n: j[i] for i, n in enumerate(EVAL_JOINT_NAMES)}
