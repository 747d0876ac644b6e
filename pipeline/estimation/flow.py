"""The learned estimator's parts: what it predicts, what it sees, and the conditional flow.

The estimator models p(θ, β, R, t | detections, camera) with a conditional normalising flow, as
ProHMR does, but conditioned on what a robot has instead of image features: the detector's COCO
keypoints (normalised camera coordinates, a detected flag, a confidence) and its camera's height,
pitch and roll from its own kinematics. The flow library is `zuko` (maintained, pure torch,
conditional flows; nflows is unmaintained and ProHMR's Glow fork is not packaged).

Target vector (``TARGET_DIM`` = 72), the flow's space, every part unbounded:

======================  ===  =================================================================
part                    dim  encoding
======================  ===  =================================================================
pose                    57   per joint and Euler axis ``logit((a - lower) / (upper - lower))``,
                             clipped to ``[EPS, 1 - EPS]`` (the joint limits hold by construction)
orientation             6    the first two columns of ``camera_from_body`` (the 6D rotation
                             representation of Zhou et al.; decoded by Gram-Schmidt)
phenotype               6    ``logit`` of the [0, 1] values
root                    3    the body root's image position (x/z, y/z, normalised camera
                             coordinates) and ``log z`` (depth along the optical axis) [log m]
======================  ===  =================================================================

Feature vector (``FEATURE_DIM`` = 71): per keypoint (x, y, detected, confidence), 0 for an
undetected keypoint, then camera height [m] - 1, pitch and roll [rad]. A flow made with
``FlowConfig.mask_grid = (cols, rows)`` also sees a coarse person mask: the segmenter's mask read at
the centres of a cols x rows grid of image cells (1 person, 0 not; row-major from the top left),
``cols * rows`` more features (:func:`mask_cells`, :func:`mask_cell_centres`).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from pipeline.body import skeleton
from pipeline.body.device import default_device
from pipeline.body.joint_limits import default_joint_limits

NUM_KEYPOINTS = len(skeleton.COCO_KEYPOINT_NAMES)
NUM_POSE = skeleton.NUM_POSE_JOINTS * 3
TARGET_SLICES: dict[str, slice] = {
    "pose": slice(0, NUM_POSE),
    "orient6d": slice(NUM_POSE, NUM_POSE + 6),
    "phenotype": slice(NUM_POSE + 6, NUM_POSE + 12),
    "root": slice(NUM_POSE + 12, NUM_POSE + 15),
}
TARGET_DIM = NUM_POSE + 15
FEATURE_DIM = NUM_KEYPOINTS * 4 + 3
EPS = 1e-3  # the logit's clip: a joint at its limit is 6.9 logits out


def camera_attitude(world_from_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Height [m], pitch and roll [rad] of OpenCV cameras ``world_from_camera`` (..., 4, 4): the
    optical centre's z, the optical axis's angle above the horizontal (+ up), and the image x
    axis's tilt about the optical axis (0: level). What a robot knows from its own kinematics."""
    T = np.asarray(world_from_camera, dtype=np.float64)
    R = T[..., :3, :3]
    height = T[..., 2, 3]
    pitch = np.arcsin(np.clip(R[..., 2, 2], -1.0, 1.0))
    roll = np.arctan2(R[..., 2, 0], -R[..., 2, 1])
    return height, pitch, roll


def _logit(p: torch.Tensor) -> torch.Tensor:
    p = p.clamp(EPS, 1.0 - EPS)
    return torch.log(p) - torch.log1p(-p)


def _safe_norm(x: torch.Tensor) -> torch.Tensor:
    """|x| over the last axis (kept), with a finite gradient at 0."""
    return torch.sqrt((x * x).sum(-1, keepdim=True) + 1e-12)


def rotation_from_6d(d6: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3): Gram-Schmidt on the two columns (a proper rotation)."""
    a, b = d6[..., 0:3], d6[..., 3:6]
    c1 = a / _safe_norm(a)
    b = b - (c1 * b).sum(-1, keepdim=True) * c1
    c2 = b / _safe_norm(b)
    c3 = torch.cross(c1, c2, dim=-1)
    return torch.stack([c1, c2, c3], dim=-1)


@dataclasses.dataclass(frozen=True)
class Targets:
    """What the flow predicts, for B bodies (torch, float32 unless given otherwise).

    pose:      (B, 19, 3) Euler angles [rad] within the joint limits
    rotation:  (B, 3, 3) camera_from_body
    phenotype: (B, 6) in [0, 1]
    root_cam:  (B, 3) the body root in the camera frame [m] (z > 0)
    """

    pose: torch.Tensor
    rotation: torch.Tensor
    phenotype: torch.Tensor
    root_cam: torch.Tensor


ROOT_LOG_DEPTH = (math.log(0.05), math.log(50.0))  # decoded root depth clamped to 5 cm .. 50 m
ROOT_IMAGE_MAX = 10.0  # decoded root image coordinates (x/z, y/z) clamped to +-10 (84 deg off axis)


class TargetCodec:
    """:class:`Targets` <-> the flow's (B, 72) vectors (see the module docstring)."""

    def __init__(self):
        lim = default_joint_limits()
        self.lower = lim.lower.float()
        self.range = (lim.upper - lim.lower).float()

    def encode(self, t: Targets, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """(B, 72) targets of ``t`` in ``dtype`` (float32: the training's; float64 for a float64
        flow's differentiable density)."""
        B = t.pose.shape[0]
        dev = t.pose.device
        pose = _logit((t.pose.to(dtype) - self.lower.to(dtype=dtype, device=dev))
                      / self.range.to(dtype=dtype, device=dev)).reshape(B, NUM_POSE)
        r = t.rotation.to(dtype)
        orient = torch.cat([r[..., :, 0], r[..., :, 1]], -1)
        phen = _logit(t.phenotype.to(dtype))
        z = t.root_cam[:, 2:3].to(dtype)
        root = torch.cat([t.root_cam[:, :2].to(dtype) / z, torch.log(z)], -1)
        return torch.cat([pose, orient, phen, root], -1)

    def decode(self, y: torch.Tensor, clamp_root: bool = False) -> Targets:
        """Targets of flow vectors y (B, 72). ``clamp_root``: the root's image position and log
        depth clamped to ``ROOT_IMAGE_MAX`` and ``ROOT_LOG_DEPTH`` (inference: a draw far out in the
        base's tail can give a log depth whose exp overflows, and inf * 0 = NaN downstream; the
        float64 :class:`pipeline.estimation.flow_distribution.WorldTargets` clamps the same box).
        Training decodes unclamped (a clamp would stop the gradient of the root losses)."""
        B = y.shape[0]
        pose = self.lower.to(y.device) + self.range.to(y.device) * torch.sigmoid(y[:, TARGET_SLICES["pose"]].reshape(B, -1, 3))
        rot = rotation_from_6d(y[:, TARGET_SLICES["orient6d"]])
        phen = torch.sigmoid(y[:, TARGET_SLICES["phenotype"]])
        root = y[:, TARGET_SLICES["root"]]
        if clamp_root:
            root = torch.cat([root[:, :2].clamp(-ROOT_IMAGE_MAX, ROOT_IMAGE_MAX), root[:, 2:3].clamp(*ROOT_LOG_DEPTH)], -1)
        z = torch.exp(root[:, 2:3])
        return Targets(pose, rot, phen, torch.cat([root[:, :2] * z, z], -1))


def features(keypoints: torch.Tensor, detected: torch.Tensor, confidence: torch.Tensor,
             camera_height: torch.Tensor, camera_pitch: torch.Tensor, camera_roll: torch.Tensor,
             mask: torch.Tensor | None = None) -> torch.Tensor:
    """The flow's conditioning (B, 71) from keypoints (B, 17, 2) in normalised camera coordinates,
    detected (B, 17) bool, confidence (B, 17), and the camera's height, pitch, roll (B,); with
    ``mask`` (B, C) (the coarse person mask's cells, :func:`mask_cells`) (B, 71 + C)."""
    det = detected.float()
    kp = keypoints.float() * det[..., None]
    per_kp = torch.cat([kp, det[..., None], confidence.float()[..., None] * det[..., None]], -1)
    cam = torch.stack([camera_height.float() - 1.0, camera_pitch.float(), camera_roll.float()], -1)
    parts = [per_kp.reshape(per_kp.shape[0], -1), cam]
    if mask is not None:
        parts.append(mask.float().reshape(mask.shape[0], -1))
    return torch.cat(parts, -1)


def mask_cell_centres(width: int, height: int, grid: tuple[int, int]) -> np.ndarray:
    """(rows * cols, 2) pixel (u, v) centres of a cols x rows grid over a width x height image,
    row-major from the top left (pixel centres at integers: cell (i, j) centre
    ((i + 0.5) W / cols - 0.5, (j + 0.5) H / rows - 0.5))."""
    cols, rows = int(grid[0]), int(grid[1])
    u = (np.arange(cols) + 0.5) * width / cols - 0.5
    v = (np.arange(rows) + 0.5) * height / rows - 0.5
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu.ravel(), vv.ravel()], -1)


def mask_cells(mask: np.ndarray | None, grid: tuple[int, int]) -> np.ndarray:
    """(rows * cols,) float32: a (H, W) bool person mask read at the grid's cell centres (nearest
    pixel); a missing mask (None: no segmenter ran, or it found nobody) is all 0."""
    cols, rows = int(grid[0]), int(grid[1])
    if mask is None:
        return np.zeros(cols * rows, np.float32)
    m = np.asarray(mask, bool)
    h, w = m.shape
    c = np.rint(mask_cell_centres(w, h, grid)).astype(int)
    return m[np.clip(c[:, 1], 0, h - 1), np.clip(c[:, 0], 0, w - 1)].astype(np.float32)


@dataclasses.dataclass(frozen=True)
class FlowConfig:
    """The conditional flow's architecture (zuko).

    transforms: coupling steps; hidden: hidden widths of each step's network; context_hidden: the
    width of the MLP that embeds the features into ``context`` dimensions; kind: "nsf"
    (rational-quadratic spline coupling) or "realnvp" (affine coupling); mask_grid: (cols, rows)
    of the coarse person mask it sees (None: keypoints and camera only, the 71 features)."""

    transforms: int = 8
    hidden: tuple[int, ...] = (256, 256)
    context: int = 128
    context_hidden: int = 256
    kind: str = "realnvp"
    mask_grid: tuple[int, int] | None = None

    def __post_init__(self):
        if self.kind not in ("nsf", "realnvp"):
            raise ValueError(f"FlowConfig.kind: expected 'nsf' or 'realnvp' (got {self.kind!r})")
        if self.mask_grid is not None:
            g = tuple(int(v) for v in self.mask_grid)
            if len(g) != 2 or min(g) < 1:
                raise ValueError(f"FlowConfig.mask_grid: expected (cols, rows) >= 1 (got {self.mask_grid!r})")
            object.__setattr__(self, "mask_grid", g)

    @property
    def feature_dim(self) -> int:
        """The conditioning's length: 71, plus cols * rows with a mask grid."""
        return FEATURE_DIM + (0 if self.mask_grid is None else self.mask_grid[0] * self.mask_grid[1])


class ConditionalFlow(torch.nn.Module):
    """p(y | features): a feature embedding and a zuko coupling flow over the 72-dim targets."""

    def __init__(self, config: FlowConfig = FlowConfig()):
        super().__init__()
        import zuko

        self.config = config
        self.embed = torch.nn.Sequential(
            torch.nn.Linear(config.feature_dim, config.context_hidden), torch.nn.SiLU(),
            torch.nn.Linear(config.context_hidden, config.context_hidden), torch.nn.SiLU(),
            torch.nn.Linear(config.context_hidden, config.context),
        )
        if config.kind == "nsf":
            self.flow = zuko.flows.NSF(TARGET_DIM, config.context, transforms=config.transforms,
                                       hidden_features=config.hidden, passes=2)
        else:
            self.flow = zuko.flows.RealNVP(TARGET_DIM, config.context, transforms=config.transforms,
                                           hidden_features=config.hidden)

    def distribution(self, feats: torch.Tensor):
        """The flow's distribution given (B, 71) features (zuko ``NormalizingFlow``)."""
        with default_device(feats.device):  # what zuko makes inside lives on the features' device too
            return self.flow(self.embed(feats))

    def log_prob(self, y: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        """(B,) log-density of targets y (B, 72) given features (B, 71)."""
        return self.distribution(feats).log_prob(y)

    def sample(self, feats: torch.Tensor, num_samples: int, generator: torch.Generator | None = None,
               temperature: float = 1.0) -> torch.Tensor:
        """(num_samples, B, 72) draws; ``generator`` makes them reproducible."""
        dist = self.distribution(feats)
        # drawn on the CPU (the same draws on every device), then moved to the features' device
        z = torch.randn((num_samples, feats.shape[0], TARGET_DIM), generator=generator, device="cpu").to(feats.device) * temperature
        return dist.transform.inv(z)

    def mode(self, feats: torch.Tensor) -> torch.Tensor:
        """(B, 72): the image of the base distribution's mode (z = 0), ProHMR's point estimate."""
        dist = self.distribution(feats)
        return dist.transform.inv(torch.zeros(feats.shape[0], TARGET_DIM, device=feats.device))

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


@torch.no_grad()
def change_of_variables_error(flow: ConditionalFlow, feats: torch.Tensor) -> float:
    """Diagnostics: mean |log p(y) - (log N(z) - log|det d y / d z|)| for y = inverse(z) over a few
    draws z: the density and the sampler agree (~0 up to float rounding)."""
    dist = flow.distribution(feats)
    z = torch.randn(4, feats.shape[0], TARGET_DIM, device="cpu").to(feats.device)
    y, ladj = dist.transform.inv.call_and_ladj(z)
    base = -0.5 * (z ** 2).sum(-1) - 0.5 * TARGET_DIM * math.log(2 * math.pi)
    return float((dist.log_prob(y) - (base - ladj)).abs().mean())
