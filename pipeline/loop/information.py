"""Information-based active measurement: the expected reduction of the posterior variance of the
pelvis-relative joints that a measurement brings, on the estimator's S samples.

numpy only (never bpy or mathutils). See docs/active_measurement.md ("information").

The state is ``x`` = the 16 non-pelvis evaluation joints minus the pelvis, flattened (D = 48 [m]),
one row per sample; a measurement is a linear-Gaussian observation ``y = h(sample) + e``,
``e ~ N(0, r^2 I)``, read on the same samples:

* a **surface point** (touch, LiDAR return, simulated measured vertex) sees vertex i along its
  normal n_i: ``h = n_i . v_i`` (a scalar; the tangential component is not observed);
* a **view** sees the image positions (u, v) of the vertices visible in it (m values).

With the samples' population covariance (``1/S``) of the anomalies ``A = [X | H]`` (centred), the
expected trace reduction of Cov(x) is the Kalman one:
``gain = tr(C_xy (C_yy + r^2 I)^-1 C_yx)``; for a scalar ``|C_xh|^2 / (var h + r^2)``.
After a choice the anomalies are updated in closed form without a refit (the ensemble square-root
filter), so the next gain is conditional on the picks so far and a batch spreads by itself: a second
point that sees what the first already saw gains little.

Fallback when no person was detected (the samples are then the prior's):
:func:`spread_points`, a farthest-point spread over the body seeded at the torso.
"""
from __future__ import annotations

import dataclasses

import numpy as np


def joint_state(joints: np.ndarray, pelvis_index: int = 0) -> np.ndarray:
    """(S, J, 3) joints [m] -> (S, 3 (J - 1)) the pelvis-relative joints without the pelvis, flattened."""
    j = np.asarray(joints, dtype=np.float64)
    if j.ndim != 3 or j.shape[2] != 3:
        raise ValueError(f"joint_state: joints must be (S, J, 3), got {j.shape}")
    rel = j - j[:, pelvis_index : pelvis_index + 1]
    keep = [k for k in range(j.shape[1]) if k != pelvis_index]
    return rel[:, keep].reshape(len(j), -1)


def normal_observations(vertices: np.ndarray, normals: np.ndarray, index: np.ndarray | None = None) -> np.ndarray:
    """(S, K) the scalar observations ``n_i . v_i^s`` of vertices ``index`` (K,) (default all).

    vertices: (S, V, 3) the samples' meshes [m]; normals: (V, 3) unit normals (of the ML mesh) or
    (S, V, 3) per sample."""
    v = np.asarray(vertices, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    idx = np.arange(v.shape[1]) if index is None else np.asarray(index, dtype=np.int64).reshape(-1)
    if n.ndim == 2:
        return np.einsum("svk,vk->sv", v[:, idx], n[idx])
    return np.einsum("svk,svk->sv", v[:, idx], n[:, idx])


def _anomalies(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    return a - a.mean(0, keepdims=True)


def view_gain(state: np.ndarray, obs: np.ndarray, noise: float) -> float:
    """Expected trace reduction of Cov(x) [m^2] by observing ``obs`` (S, m) with noise ``noise``
    (std, the units of obs) on samples ``state`` (S, D):
    ``tr(C_xy (C_yy + r^2 I)^-1 C_yx)``, computed in sample space (S x S) by the push-through
    identity ``Y (Y^T Y + c I)^-1 Y^T = G (G + c I)^-1``, ``G = Y Y^T``, ``c = S r^2``."""
    X, Y = _anomalies(state), _anomalies(obs)
    S = len(X)
    if Y.shape[0] != S:
        raise ValueError(f"view_gain: {Y.shape[0]} observation rows for {S} samples")
    if Y.shape[1] == 0:
        return 0.0
    lam, U = np.linalg.eigh(Y @ Y.T)
    lam = np.maximum(lam, 0.0)
    c = S * float(noise) ** 2
    w = lam / (lam + c) if c > 0 else (lam > 1e-12 * max(lam.max(), 1e-300)).astype(np.float64)
    Z = U.T @ X  # (S, D)
    return float((w[:, None] * Z * Z).sum() / S)


@dataclasses.dataclass
class InformationSelector:
    """Greedy information-based choice among K candidate scalar observations, with the samples'
    covariance updated in closed form after each choice.

    state: (S, D) anomalies of the pelvis-relative joints [m]
    obs:   (S, K) anomalies of the candidates' scalar observations (e.g. ``n_i . v_i``) [m]
    noise: (K,) their measurement noise std [m]

    Construct with :meth:`from_samples`."""

    state: np.ndarray
    obs: np.ndarray
    noise: np.ndarray

    @classmethod
    def from_samples(cls, state: np.ndarray, obs: np.ndarray, noise) -> "InformationSelector":
        X, H = _anomalies(state), _anomalies(obs)
        if X.shape[0] != H.shape[0]:
            raise ValueError(f"InformationSelector: {X.shape[0]} state rows but {H.shape[0]} observation rows")
        r = np.broadcast_to(np.asarray(noise, dtype=np.float64), (H.shape[1],)).copy()
        if (r <= 0).any():
            raise ValueError("InformationSelector: measurement noise must be > 0")
        return cls(X, H, r)

    @property
    def num_samples(self) -> int:
        return self.state.shape[0]

    def variance(self) -> float:
        """tr Cov(x) [m^2] now (population covariance of the samples)."""
        return float((self.state ** 2).sum() / self.num_samples)

    def gains(self) -> np.ndarray:
        """(K,) expected reduction of tr Cov(x) [m^2] by each candidate, given the choices so far:
        ``|C_xh|^2 / (var h + r^2)``."""
        S = self.num_samples
        C = self.state.T @ self.obs / S  # (D, K)
        var_h = (self.obs ** 2).sum(0) / S
        return (C ** 2).sum(0) / (var_h + self.noise ** 2)

    def condition(self, k: int) -> None:
        """Condition on candidate ``k`` having been measured (its value need not be known: the
        covariance after a linear-Gaussian update does not depend on it). The serial ensemble
        square-root update ``a' = a - alpha cov(a, h)/(var h + r^2) h`` with
        ``alpha = 1 / (1 + sqrt(r^2 / (var h + r^2)))`` gives exactly the Kalman posterior
        covariance, for the state and every other candidate."""
        S = self.num_samples
        h = self.obs[:, k].copy()
        c = float(h @ h) / S + self.noise[k] ** 2
        alpha = 1.0 / (1.0 + np.sqrt(self.noise[k] ** 2 / c))
        f = alpha / (c * S)
        self.state -= f * np.outer(h, h @ self.state)
        self.obs -= f * np.outer(h, h @ self.obs)

    def condition_block(self, obs: np.ndarray, noise: float) -> None:
        """Condition on a multi-valued observation ``obs`` (S, m) of noise ``noise`` (a view): the
        symmetric ensemble transform ``A' = U diag(sqrt(c / (lam + c))) U^T A``."""
        Y = _anomalies(obs)
        S = self.num_samples
        lam, U = np.linalg.eigh(Y @ Y.T)
        c = S * float(noise) ** 2
        T = (U * np.sqrt(c / (np.maximum(lam, 0.0) + c))) @ U.T
        self.state = T @ self.state
        self.obs = T @ self.obs

    def select(self, n: int, allowed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``n`` candidates, greedily by gain, conditioning after each (ties to the lower index).

        allowed: (K,) bool (default all). Returns (indices (n',), their gains [m^2] at the time of
        choosing); n' < n only when fewer are allowed."""
        ok = np.ones(self.obs.shape[1], bool) if allowed is None else np.asarray(allowed, bool).copy()
        out, got = [], []
        for _ in range(n):
            if not ok.any():
                break
            g = np.where(ok, self.gains(), -np.inf)
            k = int(np.argmax(g))
            out.append(k)
            got.append(float(g[k]))
            ok[k] = False
            self.condition(k)
        return np.asarray(out, dtype=np.int64), np.asarray(got)


def spread_points(points: np.ndarray, n: int, exclude_points: np.ndarray | None = None,
                  allowed: np.ndarray | None = None) -> np.ndarray:
    """``n`` indices of ``points`` (K, 3) spread over them by farthest-point sampling: the first is
    the point nearest the centroid (the torso, for a body), each next one the farthest from those
    chosen and from ``exclude_points`` (M, 3) (already measured; then the first is simply the
    farthest from them). The fallback when no person was detected."""
    p = np.asarray(points, dtype=np.float64)
    ok = np.ones(len(p), bool) if allowed is None else np.asarray(allowed, bool)
    idx = np.flatnonzero(ok)
    if len(idx) == 0 or n <= 0:
        return np.zeros(0, dtype=np.int64)
    q = p[idx]
    d = np.full(len(q), np.inf)
    if exclude_points is not None and len(exclude_points):
        for e in np.asarray(exclude_points, dtype=np.float64).reshape(-1, 3):
            d = np.minimum(d, np.linalg.norm(q - e, axis=1))
    out = []
    for _ in range(min(n, len(q))):
        k = int(np.argmin(np.linalg.norm(q - q.mean(0), axis=1))) if not np.isfinite(d).any() else int(np.argmax(d))
        out.append(int(idx[k]))
        d = np.minimum(d, np.linalg.norm(q - q[k], axis=1))
    return np.asarray(out, dtype=np.int64)
