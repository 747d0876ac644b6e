"""The pose library: named body poses in ``blend_assets/poses/*.yaml``.

File format (angles in degrees, Euler (x, y, z) per posable joint, joints not listed are 0)::

    group: standing          # standing | sitting | lying
    support: floor           # floor | seat | mattress  (what the body rests on)
    poses:
      neutral:
        description: "arms relaxed at the sides"
        joints:
          shoulder.L: [0, 35, 0]

Poses are in the body frame; lying poses are defined as if the person stood (the scene rotates
the body onto the bed). ``load_pose_library()`` returns ``{"group/name": PoseEntry}``; every pose
is checked against the joint limits. Every problem is one ``ValueError`` naming file, key and value.
"""
from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import pathlib

import numpy as np
import torch

from pipeline.body import skeleton
from pipeline.parsing import as_number, load_yaml
from pipeline.body.joint_limits import JointLimits, load_joint_limits
from pipeline.paths import POSE_SPLIT_PATH, POSES_DIR

GROUPS: tuple[str, ...] = ("standing", "sitting", "lying")
SUPPORTS: tuple[str, ...] = ("floor", "seat", "mattress")
SUPPORT_OF_GROUP: dict[str, str] = {"standing": "floor", "sitting": "seat", "lying": "mattress"}


@dataclasses.dataclass(frozen=True)
class PoseEntry:
    """One library pose. ``angles``: (19, 3) float32 [rad], ``skeleton.POSE_JOINT_NAMES`` order."""

    name: str  # e.g. "neutral"
    group: str  # standing | sitting | lying
    support: str  # floor | seat | mattress
    description: str
    angles: torch.Tensor
    source: pathlib.Path | None = None

    @property
    def key(self) -> str:
        """Library key, ``"group/name"``."""
        return f"{self.group}/{self.name}"

    def joints_deg(self) -> dict[str, tuple[float, float, float]]:
        """The non-zero joints in degrees, as in the file."""
        out = {}
        for j, n in enumerate(skeleton.POSE_JOINT_NAMES):
            a = self.angles[j].double()
            if bool(a.abs().max() > 0):
                out[n] = tuple(round(math.degrees(float(v)), 6) for v in a)
        return out


class PoseNotFoundError(KeyError):
    """A pose name not in the library (a KeyError whose message lists close names)."""

    def __str__(self) -> str:  # KeyError's default str() is the repr of its argument
        return str(self.args[0]) if self.args else ""


def _parse_pose(src: str, group: str, support: str, name: object, body: object, limits: JointLimits, path) -> PoseEntry:
    key = f"poses.{name}"
    if not isinstance(name, str) or not name or "/" in name:
        raise ValueError(f"{src}: {key}: pose name must be a non-empty string without '/', got {name!r}")
    if not isinstance(body, dict):
        raise ValueError(f"{src}: {key}: expected a mapping with 'description' and 'joints', got {body!r}")
    unknown = set(body) - {"description", "joints"}
    if unknown:
        bad = sorted(map(str, unknown))[0]
        raise ValueError(f"{src}: {key}.{bad}: unknown key (allowed: description, joints)")
    description = body.get("description", "")
    if not isinstance(description, str):
        raise ValueError(f"{src}: {key}.description: expected a string, got {description!r}")
    joints = body.get("joints") or {}
    if not isinstance(joints, dict):
        raise ValueError(f"{src}: {key}.joints: expected a mapping joint -> [x, y, z], got {joints!r}")
    angles = np.zeros((skeleton.NUM_POSE_JOINTS, 3))
    for joint, value in joints.items():
        jkey = f"{key}.joints.{joint}"
        if joint not in skeleton.POSE_JOINTS:
            close = difflib.get_close_matches(str(joint), skeleton.POSE_JOINT_NAMES, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else f" (known: {', '.join(skeleton.POSE_JOINT_NAMES)})"
            raise ValueError(f"{src}: {jkey}: unknown joint {joint!r}{hint}")
        if not isinstance(value, (list, tuple)) or len(value) != 3:
            raise ValueError(f"{src}: {jkey}: expected [x, y, z] in degrees (3 numbers), got {value!r}")
        nums = [as_number(v) for v in value]
        if any(v is None for v in nums):
            raise ValueError(f"{src}: {jkey}: angles must be finite numbers, got {value!r}")
        j = skeleton.POSE_JOINT_NAMES.index(joint)
        angles[j] = np.radians(nums)
    t = torch.from_numpy(angles)
    bad = limits.violations(t)
    if bad:
        v = bad[0]
        raise ValueError(
            f"{src}: {key}.joints.{v.joint}: {v.axis} = {v.value_deg:g} deg is outside the joint limits "
            f"[{v.lower_deg:g}, {v.upper_deg:g}] ({limits.source})"
        )
    return PoseEntry(name=name, group=group, support=support, description=description, angles=t.float(), source=path)


def load_pose_file(path: str | pathlib.Path, limits: JointLimits | None = None) -> dict[str, PoseEntry]:
    """Parse and validate one pose file: ``{"group/name": PoseEntry}``."""
    path = pathlib.Path(path)
    limits = limits or load_joint_limits()
    src = str(path)
    data = load_yaml(path)
    if not isinstance(data, dict):
        raise ValueError(f"{src}: expected a mapping with keys group, support, poses, got {type(data).__name__}")
    unknown = set(data) - {"group", "support", "poses"}
    if unknown:
        raise ValueError(f"{src}: {sorted(map(str, unknown))[0]}: unknown top-level key (allowed: group, support, poses)")
    for k in ("group", "support", "poses"):
        if k not in data:
            raise ValueError(f"{src}: {k}: missing key")
    group, support, poses = data["group"], data["support"], data["poses"]
    if group not in GROUPS:
        raise ValueError(f"{src}: group: unknown value {group!r} (allowed: {', '.join(GROUPS)})")
    if support not in SUPPORTS:
        raise ValueError(f"{src}: support: unknown value {support!r} (allowed: {', '.join(SUPPORTS)})")
    if not isinstance(poses, dict) or not poses:
        raise ValueError(f"{src}: poses: expected a non-empty mapping name -> pose, got {poses!r}")
    out = {}
    for name, body in poses.items():
        entry = _parse_pose(src, group, support, name, body, limits, path)
        out[entry.key] = entry
    return out


def load_pose_library(dir: str | pathlib.Path | None = None, limits: JointLimits | None = None) -> dict[str, PoseEntry]:
    """Every ``*.yaml`` of ``dir`` (default ``blend_assets/poses``), keyed ``"group/name"``, sorted by file then file order."""
    d = pathlib.Path(dir) if dir is not None else POSES_DIR
    if not d.is_dir():
        raise ValueError(f"{d}: pose library directory does not exist")
    files = sorted(d.glob("*.yaml"))
    if not files:
        raise ValueError(f"{d}: no *.yaml pose files")
    limits = limits or load_joint_limits()
    library: dict[str, PoseEntry] = {}
    for f in files:
        for key, entry in load_pose_file(f, limits).items():
            if key in library:
                raise ValueError(f"{f}: poses.{entry.name}: pose {key!r} is also defined in {library[key].source}")
            library[key] = entry
    return library


@functools.lru_cache(maxsize=1)
def _default_library() -> dict[str, PoseEntry]:
    return load_pose_library()


def pose_names(group: str | None = None) -> list[str]:
    """Keys of the default library, optionally of one group."""
    return [k for k, e in _default_library().items() if group is None or e.group == group]


def get_pose(name: str, library: dict[str, PoseEntry] | None = None) -> PoseEntry:
    """A pose by key ``"group/name"`` (or a bare name when it is unique), from the default library.

    Returns a copy (its ``angles`` may be modified freely). Unknown names raise ``PoseNotFoundError``
    (a ``KeyError``) listing the closest known names.
    """
    lib = library if library is not None else _default_library()
    entry = lib.get(name)
    if entry is None and "/" not in name:
        matches = [e for e in lib.values() if e.name == name]
        if len(matches) == 1:
            entry = matches[0]
        elif len(matches) > 1:
            raise PoseNotFoundError(
                f"pose name {name!r} is ambiguous: {', '.join(e.key for e in matches)}; use 'group/name'"
            )
    if entry is None:
        candidates = list(lib) + sorted({e.name for e in lib.values()})
        close = difflib.get_close_matches(name, candidates, n=5, cutoff=0.5)
        hint = f"; close names: {', '.join(close)}" if close else ""
        raise PoseNotFoundError(f"unknown pose {name!r}{hint} (library has {len(lib)} poses: {', '.join(lib)})")
    return dataclasses.replace(entry, angles=entry.angles.clone())


@functools.lru_cache(maxsize=1)
def held_out_poses() -> tuple[str, ...]:
    """The library poses held out for testing (``blend_assets/pose_split.yaml``): no estimator or
    prior is trained on them."""
    data = load_yaml(POSE_SPLIT_PATH)
    keys = data.get("test") if isinstance(data, dict) else None
    if not isinstance(keys, list) or not all(isinstance(k, str) for k in keys):
        raise ValueError(f"{POSE_SPLIT_PATH}: test: expected a list of library pose keys (got {keys!r})")
    lib = _default_library()
    unknown = [k for k in keys if k not in lib]
    if unknown:
        raise ValueError(f"{POSE_SPLIT_PATH}: test: unknown library pose(s) {unknown}")
    return tuple(keys)


def training_poses() -> tuple[str, ...]:
    """Every library pose that is not held out (``held_out_poses``)."""
    held = set(held_out_poses())
    return tuple(k for k in _default_library() if k not in held)
