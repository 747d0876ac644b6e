"""Anatomical joint limits of the 19 posable joints, loaded from ``blend_assets/joint_limits.yaml``.

The file gives, per joint (``skeleton.POSE_JOINT_NAMES``) and per Euler axis (x, y, z, see
``pipeline.rotations``), an interval ``[min, max]`` in degrees. In memory they are
``JointLimits.lower`` / ``.upper``: (19, 3) float64 tensors in radians, ``POSE_JOINT_NAMES`` order.

    limits = load_joint_limits()
    pose = limits.clamp(pose)             # differentiable (torch.clamp)
    assert limits.within(pose, tol=1e-6)
    for v in limits.violations(pose): print(v)
"""
from __future__ import annotations

import dataclasses
import functools
import math
import pathlib
from typing import Union

import numpy as np
import torch

from pipeline.body import skeleton
from pipeline.parsing import as_number, load_yaml
from pipeline.paths import JOINT_LIMITS_PATH

AXES: tuple[str, str, str] = ("x", "y", "z")

PoseLike = Union[torch.Tensor, np.ndarray]


@dataclasses.dataclass(frozen=True)
class Violation:
    """One angle outside its limits. ``batch`` is the index into the leading dims (() for one pose)."""

    batch: tuple[int, ...]
    joint: str
    axis: str
    value_deg: float
    lower_deg: float
    upper_deg: float

    def __str__(self) -> str:
        where = f"pose {list(self.batch)} " if self.batch else ""
        return (
            f"{where}{self.joint}.{self.axis} = {self.value_deg:.2f} deg outside "
            f"[{self.lower_deg:.2f}, {self.upper_deg:.2f}]"
        )


@dataclasses.dataclass(frozen=True)
class JointLimits:
    """Per-joint, per-axis limits [rad]; rows follow ``joint_names`` (``skeleton.POSE_JOINT_NAMES``)."""

    lower: torch.Tensor  # (J, 3) float64 [rad]
    upper: torch.Tensor  # (J, 3) float64 [rad]
    joint_names: tuple[str, ...] = tuple(skeleton.POSE_JOINT_NAMES)
    source: pathlib.Path | None = None

    @property
    def range(self) -> torch.Tensor:
        """(J, 3) width of every interval [rad]."""
        return self.upper - self.lower

    def lower_deg(self, joint: str) -> tuple[float, float, float]:
        return tuple(math.degrees(a) for a in self.lower[self.joint_names.index(joint)].tolist())

    def upper_deg(self, joint: str) -> tuple[float, float, float]:
        return tuple(math.degrees(a) for a in self.upper[self.joint_names.index(joint)].tolist())

    def _bounds_like(self, pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.lower.to(pose.dtype).to(pose.device), self.upper.to(pose.dtype).to(pose.device)

    def clamp(self, pose: PoseLike) -> PoseLike:
        """Clamp ``(..., J, 3)`` angles [rad] into the limits (numpy in -> numpy out).

        For torch input this is ``torch.clamp`` with tensor bounds: differentiable, gradient 1
        inside the limits and 0 for the clamped entries.
        """
        if isinstance(pose, np.ndarray):
            return np.clip(pose, self.lower.numpy().astype(pose.dtype), self.upper.numpy().astype(pose.dtype))
        _check_shape(pose, len(self.joint_names))
        lo, hi = self._bounds_like(pose)
        return torch.clamp(pose, lo, hi)

    def within_mask(self, pose: PoseLike, tol: float = 1e-6) -> torch.Tensor:
        """Bool tensor of the leading dims of ``(..., J, 3)``: True where every angle is within the limits ± tol [rad]."""
        p = _as_tensor(pose)
        _check_shape(p, len(self.joint_names))
        lo, hi = self._bounds_like(p)
        ok = (p >= lo - tol) & (p <= hi + tol)
        return ok.flatten(-2).all(-1)

    def within(self, pose: PoseLike, tol: float = 1e-6) -> bool:
        """True when every angle of every pose in ``(..., J, 3)`` is within the limits ± tol [rad]."""
        return bool(self.within_mask(pose, tol).all())

    def violations(self, pose: PoseLike, tol: float = 1e-6) -> list[Violation]:
        """Every angle of ``(..., J, 3)`` [rad] outside the limits by more than ``tol`` [rad]."""
        p = _as_tensor(pose).detach().to(torch.float64).cpu()
        _check_shape(p, len(self.joint_names))
        bad = (p < self.lower - tol) | (p > self.upper + tol)
        out = []
        for idx in torch.nonzero(bad).tolist():
            *batch, j, a = idx
            out.append(
                Violation(
                    batch=tuple(batch),
                    joint=self.joint_names[j],
                    axis=AXES[a],
                    value_deg=math.degrees(float(p[tuple(idx)])),
                    lower_deg=math.degrees(float(self.lower[j, a])),
                    upper_deg=math.degrees(float(self.upper[j, a])),
                )
            )
        return out


def _as_tensor(pose: PoseLike) -> torch.Tensor:
    return torch.from_numpy(np.asarray(pose)) if isinstance(pose, np.ndarray) else pose


def _check_shape(pose: torch.Tensor, n_joints: int) -> None:
    if pose.dim() < 2 or tuple(pose.shape[-2:]) != (n_joints, 3):
        raise ValueError(f"pose must have shape (..., {n_joints}, 3), got {tuple(pose.shape)}")


def parse_joint_limits(data: object, source: pathlib.Path | str = "<joint limits>") -> JointLimits:
    """Validate the parsed YAML document of a joint limits file (see ``load_joint_limits``)."""
    src = str(source)

    def fail(key: str, msg: str) -> ValueError:
        return ValueError(f"{src}: {key}: {msg}")

    if not isinstance(data, dict) or "joints" not in data:
        raise ValueError(f"{src}: expected a mapping with a 'joints' key, got {type(data).__name__}")
    unknown_top = set(data) - {"joints", "units"}
    if unknown_top:
        raise fail(sorted(map(str, unknown_top))[0], "unknown top-level key (allowed: joints, units)")
    units = data.get("units", "degrees")
    if units not in ("degrees", "deg"):
        raise fail("units", f"value {units!r} not supported (only 'degrees')")
    joints = data["joints"]
    if not isinstance(joints, dict):
        raise fail("joints", f"expected a mapping joint name -> axes, got {joints!r}")
    names = skeleton.POSE_JOINT_NAMES
    for name in joints:
        if name not in names:
            raise fail(f"joints.{name}", f"unknown joint {name!r} (known: {', '.join(names)})")
    lower = np.zeros((len(names), 3))
    upper = np.zeros((len(names), 3))
    for j, name in enumerate(names):
        if name not in joints:
            raise fail(f"joints.{name}", "joint missing (every posable joint needs limits)")
        axes = joints[name]
        if not isinstance(axes, dict):
            raise fail(f"joints.{name}", f"expected a mapping with keys x, y, z, got {axes!r}")
        for axis in axes:
            if axis not in AXES:
                raise fail(f"joints.{name}.{axis}", "unknown axis (allowed: x, y, z)")
        for a, axis in enumerate(AXES):
            key = f"joints.{name}.{axis}"
            if axis not in axes:
                raise fail(key, "axis missing (need x, y and z)")
            value = axes[axis]
            if not isinstance(value, (list, tuple)) or len(value) != 2:
                raise fail(key, f"expected [min, max] in degrees, got {value!r}")
            lo, hi = as_number(value[0]), as_number(value[1])
            if lo is None or hi is None:
                raise fail(key, f"min and max must be finite numbers, got {value!r}")
            if lo > hi:
                raise fail(key, f"min > max in {value!r}")
            if not lo <= 0.0 <= hi:
                raise fail(key, f"the zero (rest) pose must lie within the limits, got {value!r}")
            lower[j, a], upper[j, a] = math.radians(lo), math.radians(hi)
    return JointLimits(
        lower=torch.from_numpy(lower),
        upper=torch.from_numpy(upper),
        source=pathlib.Path(source) if not isinstance(source, pathlib.Path) else source,
    )


def load_joint_limits(path: str | pathlib.Path | None = None) -> JointLimits:
    """Load and validate a joint limits YAML file (default ``blend_assets/joint_limits.yaml``).

    Raises one ``ValueError`` naming the file, the key and the value for an unknown or missing
    joint, a missing or unknown axis, a non-number, ``min > max`` or a range excluding 0.
    """
    if path is None:
        return default_joint_limits()
    p = pathlib.Path(path)
    return parse_joint_limits(load_yaml(p), p)


@functools.lru_cache(maxsize=1)
def default_joint_limits() -> JointLimits:
    """The repository's joint limits, parsed once per process (JointLimits is immutable by convention)."""
    return parse_joint_limits(load_yaml(JOINT_LIMITS_PATH), JOINT_LIMITS_PATH)


def clamp(pose: PoseLike, limits: JointLimits | None = None) -> PoseLike:
    """``(limits or default).clamp(pose)``: differentiable clamp of ``(..., 19, 3)`` angles [rad]."""
    return (limits or default_joint_limits()).clamp(pose)


def within(pose: PoseLike, tol: float = 1e-6, limits: JointLimits | None = None) -> bool:
    return (limits or default_joint_limits()).within(pose, tol)


def violations(pose: PoseLike, tol: float = 1e-6, limits: JointLimits | None = None) -> list[Violation]:
    return (limits or default_joint_limits()).violations(pose, tol)
