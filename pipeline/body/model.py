"""The human body model: a batched, differentiable wrapper over Anny.

Shapes: B bodies, V = 13,718 vertices, F = 27,420 triangles, J = 19 posable joints
(``skeleton.POSE_JOINT_NAMES``), 17 evaluation joints, 17 COCO keypoints, 6 phenotype values.

World placement follows the paper: ``V = R_p V_local + t_p`` where ``V_local`` is Anny's body
frame (+Z up, the person faces -Y, the person's left is +X, origin at the root bone's head),
``R_p = axis_angle(global_orient)`` and ``t_p = transl``.
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import sys
from typing import Sequence

import numpy as np
import torch

from pipeline.body import skeleton
from pipeline.body.device import default_device, module_on
from pipeline.rotations import axis_angle_to_matrix, euler_xyz_to_matrix

PHENOTYPE_NAMES: list[str] = ["gender", "age", "muscle", "weight", "height", "proportions"]


@dataclasses.dataclass
class BodyParams:
    """Parameters of B bodies.

    pose:          (B, J, 3) Euler angles [rad] of the posable joints, ``skeleton.POSE_JOINT_NAMES`` order.
    global_orient: (B, 3) rotation vector of ``world_from_body`` [rad].
    transl:        (B, 3) world position of the body-frame origin (root bone head) [m].
    phenotype:     (B, 6) Anny phenotype values in [0, 1], ``PHENOTYPE_NAMES`` order.
    """

    pose: torch.Tensor
    global_orient: torch.Tensor
    transl: torch.Tensor
    phenotype: torch.Tensor

    def tensors(self) -> tuple[torch.Tensor, ...]:
        return (self.pose, self.global_orient, self.transl, self.phenotype)

    @property
    def batch_size(self) -> int:
        return int(self.pose.shape[0])

    @staticmethod
    def neutral(batch_size: int = 1, dtype: torch.dtype = torch.float32) -> "BodyParams":
        return BodyParams(
            pose=torch.zeros(batch_size, skeleton.NUM_POSE_JOINTS, 3, dtype=dtype),
            global_orient=torch.zeros(batch_size, 3, dtype=dtype),
            transl=torch.zeros(batch_size, 3, dtype=dtype),
            phenotype=torch.full((batch_size, len(PHENOTYPE_NAMES)), 0.5, dtype=dtype),
        )

    def to(self, dtype: torch.dtype | None = None, device: str | torch.device | None = None) -> "BodyParams":
        return BodyParams(*(t.to(dtype=dtype, device=device) for t in self.tensors()))

    def index(self, i: int) -> "BodyParams":
        """The i-th body as a batch of one."""
        return BodyParams(*(t[i : i + 1] for t in self.tensors()))

    def to_dict(self, i: int = 0) -> dict:
        """JSON-ready description of body ``i`` (angles per joint name, phenotype per name)."""
        return {
            "pose": {n: [float(a) for a in self.pose[i, j]] for j, n in enumerate(skeleton.POSE_JOINT_NAMES)},
            "global_orient": [float(a) for a in self.global_orient[i]],
            "transl": [float(a) for a in self.transl[i]],
            "phenotype": {n: float(self.phenotype[i, k]) for k, n in enumerate(PHENOTYPE_NAMES)},
        }


@dataclasses.dataclass
class BodyOutput:
    """Posed bodies in the world frame.

    vertices:    (B, V, 3) [m]
    joints:      (B, 17, 3) evaluation joints, ``skeleton.EVAL_JOINT_NAMES`` order [m]
    keypoints:   (B, 17, 3) COCO-17 keypoints from Anny's regressor [m]
    bone_heads:  (B, 104, 3) heads of all rig bones, ``BodyModel.bone_labels`` order [m]
    """

    vertices: torch.Tensor
    joints: torch.Tensor
    keypoints: torch.Tensor
    bone_heads: torch.Tensor


def default_cache_dir() -> str:
    return os.environ.get("ANNY_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "anny"))


@contextlib.contextmanager
def _quiet_native_stderr():
    """Silence what native libraries print on fd 2 while they initialise (warp's missing-CUDA note)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


@functools.lru_cache(maxsize=None)
def _load_anny():
    """Anny is slow to build the first time (its cache): load it once per process."""
    with _quiet_native_stderr():
        try:  # Anny's skinning kernels use warp, which otherwise prints a banner at start-up
            import warp

            warp.config.log_level = warp.LOG_WARNING
            warp.init()
        except ImportError:  # pragma: no cover - warp is a dependency of anny
            pass
    import anny

    _cache_skinning_kernel()
    model = anny.Anny()
    coco = anny.KeypointsRegressor.coco(model, labels=skeleton.COCO_KEYPOINT_NAMES)
    return model, coco


def _cache_skinning_kernel() -> None:
    """Anny's warp skinning builds its ``@wp.kernel`` anew in every forward
    (``anny.skinning.warp_skinning.get_kernel``), and warp then re-hashes the kernel's source: about
    a tenth of the fit's time (7-13 % in paired runs). The kernel depends only on its
    arguments (bone count and dtypes), so one per argument set is kept: the same kernel, the same
    compiled module, the same numbers (tests/pipeline/body/test_body_model.py). Idempotent."""
    try:
        from anny.skinning import warp_skinning
    except ImportError:  # pragma: no cover - another skinning backend: nothing to cache
        return
    get_kernel = warp_skinning.get_kernel
    if not getattr(get_kernel, "_hmr_cached", False):
        cached = functools.lru_cache(maxsize=64)(get_kernel)
        cached._hmr_cached = True
        warp_skinning.get_kernel = cached


class BodyModel(torch.nn.Module):
    """Anny with our posable joints, evaluation joints, COCO keypoints and body parts."""

    def __init__(self, dtype: torch.dtype = torch.float32, device: str | torch.device | None = None):
        super().__init__()
        self.device = torch.device("cpu" if device is None else device)
        anny_model, coco = _load_anny()
        anny_model = module_on(anny_model, self.device)  # itself on the CPU; else a copy, once per device
        self._anny = anny_model
        self._coco_weights = coco.regression_weights.to(dtype=dtype, device=self.device)  # (17, V)
        self.dtype = dtype
        self.bone_labels: list[str] = list(anny_model.bone_labels)
        self._pose_bone_index = torch.tensor(
            [self.bone_labels.index(b) for b in skeleton.POSE_JOINTS.values()], dtype=torch.long, device=self.device
        )
        kinds, bones = zip(*skeleton.EVAL_JOINTS.values())
        self._eval_bone_index = torch.tensor(
            [self.bone_labels.index(b) if k == "head" else 0 for k, b in zip(kinds, bones)], dtype=torch.long,
            device=self.device,
        )
        self._eval_is_ears = torch.tensor([k == "ears" for k in kinds], device=self.device)
        self._on: dict[str, BodyModel] = {}
        self._ear_index = [skeleton.COCO_KEYPOINT_NAMES.index(n) for n in ("left_ear", "right_ear")]
        self.faces: np.ndarray = anny_model.faces.cpu().numpy().astype(np.int64)  # (F, 3)
        self.vertex_parts: np.ndarray = self._vertex_parts()  # (V,) part ids 1..16
        self.face_parts: np.ndarray = self._face_parts()  # (F,) part ids 1..16

    def on(self, device: str | torch.device | None) -> "BodyModel":
        """This model computing on ``device`` (None: this one): itself where it already does, else a
        copy made once and kept (the same dtype; Anny's data moved there). Its outputs live on
        ``device``; its inputs may be anywhere (moved in)."""
        device = self.device if device is None else torch.device(device)
        if device == self.device:
            return self
        key = str(device)
        if key not in self._on:
            self._on[key] = BodyModel(self.dtype, device)
        return self._on[key]

    @property
    def num_vertices(self) -> int:
        return int(self._anny.template_vertices.shape[0])

    def _vertex_parts(self) -> np.ndarray:
        weights = self._anny.vertex_bone_weights.cpu().numpy()  # (V, 9)
        indices = self._anny.vertex_bone_indices.cpu().numpy()  # (V, 9)
        bone_part = np.array([skeleton.BODY_PART_IDS[skeleton.part_of_bone(b)] for b in self.bone_labels])
        n_parts = len(skeleton.BODY_PART_NAMES)
        per_part = np.zeros((weights.shape[0], n_parts + 1))
        np.add.at(per_part, (np.arange(weights.shape[0])[:, None], bone_part[indices]), weights)
        return per_part.argmax(1).astype(np.int32)

    def _face_parts(self) -> np.ndarray:
        vp = self.vertex_parts[self.faces]  # (F, 3)
        # majority vote of the three corners; with three different parts, the first corner's
        a, b, c = vp[:, 0], vp[:, 1], vp[:, 2]
        return np.where((b == c) & (a != b), b, a).astype(np.int32)

    def forward(self, params: BodyParams) -> BodyOutput:
        out, to_world = self._posed_local(params)
        dtype = self._anny.dtype
        v_local = out["vertices"]
        heads = out["bone_poses"][:, :, :3, 3]
        kp_local = torch.einsum("kv,bvd->bkd", self._coco_weights.to(dtype), v_local)
        ears = kp_local[:, self._ear_index].mean(1, keepdim=True)
        joints_local = torch.where(self._eval_is_ears[None, :, None], ears, heads[:, self._eval_bone_index])
        return BodyOutput(
            vertices=to_world(v_local),
            joints=to_world(joints_local),
            keypoints=to_world(kp_local),
            bone_heads=to_world(heads),
        )

    def vertices(self, params: BodyParams) -> torch.Tensor:
        """(B, V, 3) world vertices of ``params``, exactly ``forward(params).vertices`` (the same
        operations) without the joints and keypoints (a third of the time of a batched forward)."""
        out, to_world = self._posed_local(params)
        return to_world(out["vertices"])

    def _posed_local(self, params: BodyParams):
        """Anny's output in the body frame and the map ``to_world`` (body -> world, in ``self.dtype``)."""
        B = params.batch_size
        dtype, dev = self._anny.dtype, self.device
        pose = params.pose.to(dtype=dtype, device=dev)
        R_joints = euler_xyz_to_matrix(pose)  # (B, J, 3, 3)
        n_bones = len(self.bone_labels)
        deltas = torch.eye(4, dtype=dtype, device=dev).repeat(B, n_bones, 1, 1)
        rot = deltas[:, :, :3, :3].index_copy(1, self._pose_bone_index, R_joints)
        deltas = torch.cat(
            [torch.cat([rot, deltas[:, :, :3, 3:]], -1), deltas[:, :, 3:, :]], -2
        )
        with default_device(dev):  # what Anny and roma create inside lives on the model's device too
            out = self._anny(
                pose_parameters=deltas,
                phenotype_kwargs=params.phenotype.to(dtype=dtype, device=dev),
            )
        R_p = axis_angle_to_matrix(params.global_orient.to(dtype=dtype, device=dev))  # (B, 3, 3)
        t_p = params.transl.to(dtype=dtype, device=dev)[:, None, :]

        def to_world(x: torch.Tensor) -> torch.Tensor:
            # x R^T + t in one fused batched product (the same float64 arithmetic as ``x @ R.T + t``,
            # about half the time of the two separate operations on (64, 13718, 3))
            return torch.baddbmm(t_p, x, R_p.transpose(-1, -2)).to(self.dtype)

        return out, to_world


def stack_params(items: Sequence[BodyParams]) -> BodyParams:
    """Concatenate several batches of parameters."""
    return BodyParams(*(torch.cat(ts, 0) for ts in zip(*(p.tensors() for p in items))))
