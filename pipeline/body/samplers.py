"""Random poses and body shapes.

* ``sample_pose``: a random library pose of a group, perturbed by Gaussian noise whose per-joint,
  per-axis scale is a fraction of that joint's range (``blend_assets/joint_limits.yaml``), clamped
  to the limits. Plausible poses near the library, not uniform over the whole limit box.
* ``sample_phenotype``: Anny phenotype vectors of adults whose stature and mass fall in given
  ranges (default: the paper's subjects, 163-187 cm, 60-110 kg), by rejection sampling with the
  body model: stature = max z - min z of the rest (zero-pose) mesh, mass = closed-mesh volume x
  985 kg/m^3.
* ``measure_body``: that stature and mass of given phenotypes.

Both samplers are deterministic for a given generator state; they accept a ``torch.Generator``, a
``numpy.random.Generator`` or an int seed.
"""
from __future__ import annotations

import functools
from typing import Sequence, Union

import numpy as np
import torch

from pipeline.body.model import PHENOTYPE_NAMES, BodyModel, BodyParams
from pipeline.body.joint_limits import JointLimits, load_joint_limits
from pipeline.body.pose_library import GROUPS, PoseEntry, load_pose_library

RNG = Union[torch.Generator, np.random.Generator, int]

BODY_DENSITY_KG_M3 = 985.0
"""Whole-body density used to turn mesh volume into mass (lungs included; ~985 kg/m^3)."""

# Anny's age parameter (0..1) against age in years, from Anny's own calibration
# (anny/data/shape_calibration/*.pth, "morphological_age_mapping", equal for boys and girls):
# piecewise linear, 18 years = 0.77, 64 years = 0.83, 110 years = 1.0.
ANNY_AGE_ANCHORS = (0.0, 0.05, 0.215, 0.415, 0.67, 0.77, 0.83, 1.0)
AGE_YEARS_ANCHORS = (0.0, 1.0, 4.0, 11.0, 16.0, 18.0, 64.0, 110.0)

PAPER_HEIGHT_RANGE_M = (1.63, 1.87)
PAPER_MASS_RANGE_KG = (60.0, 110.0)


def years_to_anny_age(years: torch.Tensor | float) -> torch.Tensor:
    """Age in years -> Anny's age parameter (piecewise linear over Anny's calibration anchors)."""
    y = torch.as_tensor(years, dtype=torch.float64)
    xs = torch.tensor(AGE_YEARS_ANCHORS, dtype=torch.float64)
    ys = torch.tensor(ANNY_AGE_ANCHORS, dtype=torch.float64)
    y = y.clamp(xs[0], xs[-1])
    i = torch.searchsorted(xs, y.contiguous(), right=True).clamp(1, len(xs) - 1)
    x0, x1, y0, y1 = xs[i - 1], xs[i], ys[i - 1], ys[i]
    return y0 + (y - x0) / (x1 - x0) * (y1 - y0)


# --------------------------------------------------------------------------------------- randomness


class _Rand:
    """Uniform / normal / integer draws from a torch or numpy generator (float64 torch tensors out)."""

    def __init__(self, rng: RNG):
        if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
            rng = torch.Generator().manual_seed(int(rng))
        if not isinstance(rng, (torch.Generator, np.random.Generator)):
            raise TypeError(f"expected a torch.Generator, numpy Generator or int seed, got {type(rng).__name__}")
        self.rng = rng

    def uniform(self, shape: tuple[int, ...], low=0.0, high=1.0) -> torch.Tensor:
        if isinstance(self.rng, torch.Generator):
            u = torch.rand(shape, generator=self.rng, dtype=torch.float64)
        else:
            u = torch.from_numpy(self.rng.random(shape))
        return low + (high - low) * u

    def normal(self, shape: tuple[int, ...]) -> torch.Tensor:
        if isinstance(self.rng, torch.Generator):
            return torch.randn(shape, generator=self.rng, dtype=torch.float64)
        return torch.from_numpy(self.rng.standard_normal(shape))

    def integers(self, high: int, n: int) -> torch.Tensor:
        if isinstance(self.rng, torch.Generator):
            return torch.randint(0, high, (n,), generator=self.rng)
        return torch.from_numpy(self.rng.integers(0, high, n)).long()


# -------------------------------------------------------------------------------------------- poses


# Default noise std per joint, as a fraction of the joint's range (upper - lower), by joint kind.
# Legs get less: the support (floor, seat, mattress) must keep touching the feet / thighs / back.
DEFAULT_NOISE_FRAC: dict[str, float] = {
    "spine": 0.08, "neck": 0.10, "head": 0.10, "clavicle": 0.08, "shoulder": 0.08,
    "elbow": 0.08, "wrist": 0.10, "hip": 0.04, "knee": 0.04, "ankle": 0.06,
}


def noise_scale(limits: JointLimits, noise_frac: float | dict[str, float] | None = None) -> torch.Tensor:
    """(J, 3) noise std [rad]: ``frac x (upper - lower)``; ``noise_frac`` is one fraction for all
    joints or a mapping joint kind ("hip", "elbow", ...) or full joint name -> fraction (missing
    kinds take ``DEFAULT_NOISE_FRAC``)."""
    if noise_frac is None or isinstance(noise_frac, dict):
        table = {**DEFAULT_NOISE_FRAC, **(noise_frac or {})}
        fracs = []
        for name in limits.joint_names:
            kind = name.split(".")[0].split("_")[0]
            fracs.append(table.get(name, table.get(kind, 0.08)))
        frac = torch.tensor(fracs, dtype=torch.float64)[:, None]
    else:
        frac = torch.tensor(float(noise_frac), dtype=torch.float64)
    return frac * limits.range


@functools.lru_cache(maxsize=1)
def _default_pose_library() -> dict[str, PoseEntry]:
    return load_pose_library()


def sample_pose(
    generator: RNG,
    group: str | None = None,
    n: int = 1,
    *,
    noise_frac: float | dict[str, float] | None = None,
    library: dict[str, PoseEntry] | None = None,
    limits: JointLimits | None = None,
    return_base: bool = False,
) -> torch.Tensor | tuple[torch.Tensor, list[str]]:
    """``n`` random poses, (n, 19, 3) float32 [rad], within the joint limits.

    Each is a uniformly chosen library pose of ``group`` ("standing" | "sitting" | "lying"; None:
    any) plus independent Gaussian noise of std ``noise_frac`` x (upper - lower) per joint and axis
    (``noise_scale``; by default ``DEFAULT_NOISE_FRAC``: 4 % of the range for hips and knees, ~6 deg
    on hip flexion, 8 % for shoulders, ~18 deg on shoulder flexion, 1.6-4 deg per spine
    segment), clamped to the limits. With ``return_base`` also returns the library keys the samples start from.
    """
    if group is not None and group not in GROUPS:
        raise ValueError(f"unknown pose group {group!r} (known: {', '.join(GROUPS)}, or None for any)")
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    lib = library if library is not None else _default_pose_library()
    limits = limits or load_joint_limits()
    keys = [k for k, e in lib.items() if group is None or e.group == group]
    if not keys:
        raise ValueError(f"the pose library has no poses of group {group!r}")
    rand = _Rand(generator)
    base = torch.stack([lib[k].angles.double() for k in keys])  # (K, J, 3)
    pick = rand.integers(len(keys), n)
    noise = rand.normal((n, *base.shape[1:])) * noise_scale(limits, noise_frac)
    poses = limits.clamp(base[pick] + noise).float()
    if return_base:
        return poses, [keys[int(i)] for i in pick]
    return poses


# ---------------------------------------------------------------------------------------- phenotype


@functools.lru_cache(maxsize=1)
def _default_model() -> BodyModel:
    return BodyModel()


def _signed_volume(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """(B, V, 3), (F, 3) -> (B,) volume enclosed by a closed, consistently oriented triangle mesh."""
    v0, v1, v2 = vertices[:, faces[:, 0]], vertices[:, faces[:, 1]], vertices[:, faces[:, 2]]
    return (torch.cross(v0, v1, dim=-1) * v2).sum(-1).sum(-1) / 6.0


def measure_body(
    phenotype: torch.Tensor | Sequence[float], model: BodyModel | None = None, batch_size: int = 256
) -> tuple[torch.Tensor, torch.Tensor]:
    """Stature [m] and mass [kg] of Anny bodies with these phenotypes, in the rest (zero) pose.

    ``phenotype``: (6,) or (B, 6) in ``PHENOTYPE_NAMES`` order. Returns two (B,) float64 tensors
    (0-d for a (6,) input). Stature = max z - min z of the rest mesh (the A-pose keeps the arms
    below the head); mass = |divergence-theorem volume| of the closed mesh x ``BODY_DENSITY_KG_M3``.
    """
    model = model or _default_model()
    ph = torch.as_tensor(phenotype, dtype=torch.float64)
    single = ph.dim() == 1
    ph = ph.reshape(-1, len(PHENOTYPE_NAMES))
    faces = torch.as_tensor(model.faces, dtype=torch.long)
    heights, masses = [], []
    with torch.no_grad():
        for start in range(0, ph.shape[0], batch_size):
            chunk = ph[start : start + batch_size]
            params = BodyParams.neutral(chunk.shape[0], dtype=torch.float64)
            params.phenotype = chunk
            v = model(params).vertices.double()
            heights.append(v[..., 2].amax(1) - v[..., 2].amin(1))
            masses.append(_signed_volume(v, faces).abs() * BODY_DENSITY_KG_M3)
    h, m = torch.cat(heights), torch.cat(masses)
    return (h[0], m[0]) if single else (h, m)


MEASURE_CHUNK = 16  # candidates measured per forward in sample_phenotype (a speed setting only)


def sample_phenotype(
    rng: RNG,
    n: int = 1,
    height_range_m: tuple[float, float] = PAPER_HEIGHT_RANGE_M,
    mass_range_kg: tuple[float, float] = PAPER_MASS_RANGE_KG,
    *,
    age_range_years: tuple[float, float] = (20.0, 65.0),
    gender_range: tuple[float, float] = (0.0, 1.0),
    muscle_range: tuple[float, float] = (0.0, 1.0),
    weight_range: tuple[float, float] = (0.0, 1.0),
    height_range: tuple[float, float] = (0.0, 1.0),
    proportions_range: tuple[float, float] = (0.0, 1.0),
    batch_size: int = 256,
    max_candidates: int = 100_000,
    model: BodyModel | None = None,
    return_measurements: bool = False,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``n`` Anny phenotypes, (n, 6) float32 in ``PHENOTYPE_NAMES`` order, of adults in the given ranges.

    Candidates are uniform in the given parameter ranges (gender 0 = male, 1 = female; age drawn
    uniformly in years and mapped to Anny's age parameter, ``years_to_anny_age``); each batch of
    ``batch_size`` is measured with ``measure_body`` and the candidates whose stature is in
    ``height_range_m`` and mass in ``mass_range_kg`` are kept, in draw order, until ``n`` are found.
    Deterministic for a given generator state. Raises ``RuntimeError`` after ``max_candidates``
    draws without enough accepted (ranges that Anny cannot produce). With ``return_measurements``
    also returns the (n,) statures [m] and masses [kg].
    """
    for label, (lo, hi) in {
        "height_range_m": height_range_m, "mass_range_kg": mass_range_kg, "age_range_years": age_range_years,
    }.items():
        if not lo <= hi:
            raise ValueError(f"{label}: min > max in {(lo, hi)}")
    param_ranges = [gender_range, None, muscle_range, weight_range, height_range, proportions_range]
    for name, r in zip(PHENOTYPE_NAMES, param_ranges):
        if r is not None and not 0.0 <= r[0] <= r[1] <= 1.0:
            raise ValueError(f"{name}_range must satisfy 0 <= min <= max <= 1, got {r}")
    model = model or _default_model()
    rand = _Rand(rng)
    kept, kept_h, kept_m = [], [], []
    found, drawn = 0, 0
    while found < n:
        if drawn >= max_candidates:
            raise RuntimeError(
                f"sample_phenotype: only {found} of {n} accepted after {drawn} candidates; "
                f"height {height_range_m} m, mass {mass_range_kg} kg may be out of Anny's reach with these ranges"
            )
        cols = []
        for name, r in zip(PHENOTYPE_NAMES, param_ranges):
            if name == "age":
                cols.append(years_to_anny_age(rand.uniform((batch_size,), *age_range_years)))
            else:
                cols.append(rand.uniform((batch_size,), *r))
        cand = torch.stack(cols, 1)
        drawn += batch_size
        # measure the batch in draw order, a few at a time, and stop once n are accepted: the same
        # phenotypes (the first accepted in draw order) and generator state as measuring it all
        for start in range(0, batch_size, MEASURE_CHUNK):
            chunk = cand[start : start + MEASURE_CHUNK]
            h, m = measure_body(chunk, model, MEASURE_CHUNK)
            ok = (h >= height_range_m[0]) & (h <= height_range_m[1]) & (m >= mass_range_kg[0]) & (m <= mass_range_kg[1])
            kept.append(chunk[ok])
            kept_h.append(h[ok])
            kept_m.append(m[ok])
            found += int(ok.sum())
            if found >= n:
                break
    phen = torch.cat(kept)[:n].float()
    if return_measurements:
        return phen, torch.cat(kept_h)[:n], torch.cat(kept_m)[:n]
    return phen
