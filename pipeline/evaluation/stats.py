"""Summary statistics of per-case results: mean with a bootstrap confidence interval, mean ± std."""
from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Interval:
    """A mean and its two-sided ``level`` confidence interval [lo, hi] (same unit as the data)."""

    mean: float
    lo: float
    hi: float
    n: int
    level: float = 0.95

    def to_dict(self) -> dict:
        return {"mean": self.mean, "lo": self.lo, "hi": self.hi, "n": self.n, "level": self.level}

    def fmt(self, digits: int = 1) -> str:
        return f"{self.mean:.{digits}f} [{self.lo:.{digits}f}, {self.hi:.{digits}f}]"


def bootstrap_ci(values, num_resamples: int = 2000, level: float = 0.95, seed: int = 0) -> Interval:
    """Percentile bootstrap interval of the mean of ``values`` (n,) over resamples of the cases.

    Deterministic for a given ``seed``. With one value the interval is that value; with none,
    every field is NaN and n = 0."""
    x = np.asarray(values, dtype=np.float64).reshape(-1)
    x = x[np.isfinite(x)]
    n = len(x)
    if n == 0:
        return Interval(float("nan"), float("nan"), float("nan"), 0, level)
    m = float(x.mean())
    if n == 1:
        return Interval(m, m, m, 1, level)
    rng = np.random.default_rng([seed, 7331])
    idx = rng.integers(0, n, size=(num_resamples, n))
    means = x[idx].mean(axis=1)
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [a, 1.0 - a])
    return Interval(m, float(lo), float(hi), n, level)


def mean_std(values) -> tuple[float, float, int]:
    """(mean, sample std (ddof 1, 0 for one value), n) of the finite values; NaNs for none."""
    x = np.asarray(values, dtype=np.float64).reshape(-1)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return float("nan"), float("nan"), 0
    return float(x.mean()), float(x.std(ddof=1)) if len(x) > 1 else 0.0, len(x)
