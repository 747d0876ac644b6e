"""The BlazePose-like detector model: what BlazePose really does on the studio's Cycles renders,
as a :class:`pipeline.estimation.training_data.DetectorModel` for render-free training data.

Fitted (:func:`fit_blazepose_like`) to BlazePose's output on Cycles renders of ``generate``
datasets against their exact labels (``hmr-studio fit-detector-model``; the committed fit and its
data: ``blend_assets/detector_models/blazepose/``, docs/detectors.md). Per view, given the ground
truth (keypoint pixels, in-frame and visibility flags, depths along the optical axis):

1. **Person found** with probability ``sigmoid(w . [1, truncation, log distance, visible
   fraction, face fraction])``: truncation = the fraction of the 17 keypoints outside the image,
   distance = the median keypoint depth [m], visible fraction = the fraction in frame and not
   occluded, face fraction = the same of the five face keypoints (BlazePose's person detector is
   anchored on the face). Not found: nothing is reported.
2. **Left-right swap** of the whole body with probability ``swap_rate`` (BlazePose's typical
   failure on people seen from behind): keypoint k reports where its mirror keypoint is.
3. Each keypoint's **class**: ``visible`` (in frame, not occluded), ``occluded`` (in frame,
   hidden), ``outside`` (in front of the camera, outside the image); behind the camera: never
   reported. Its **position error** is Gaussian per image axis with a standard deviation that is
   a length at the keypoint's depth (``error_m[k]`` x ``class_scale[class]`` metres, so
   ``f / depth`` pixels: errors grow with the body's image size); with probability
   ``outlier_rate[class]`` it is instead an outlier of ``outlier_m[class]`` metres.
4. Its **confidence** (BlazePose's landmark visibility) is drawn from
   ``Beta(confidence_beta[class])``: BlazePose's confident guesses for occluded and truncated
   keypoints come from here.
5. Reported (detected, confidence > 0) where the noisy position lies in the image, as
   :class:`pipeline.sensing.blazepose.BlazePoseDetector` reports a landmark.

numpy only; no bpy, no mediapipe (the model runs where BlazePose does not).
"""
from __future__ import annotations

import dataclasses
import json
import math
import pathlib
from typing import Sequence

import numpy as np

from pipeline.body import skeleton
from pipeline.camera import HSR_HFOV_RAD, HSR_IMAGE_SIZE, Intrinsics

__all__ = ["KEYPOINT_CLASSES", "DEFAULT_BLAZEPOSE_MODEL", "BlazePoseLikeDetectorModel", "DetectorFitData",
           "fit_blazepose_like", "keypoint_classes", "found_features", "swapped_views", "mirror_index"]

KEYPOINT_CLASSES: tuple[str, ...] = ("visible", "occluded", "outside")
BEHIND = -1  # class of a keypoint behind (or at) the camera: never reported
MIN_DEPTH_M = 0.05
DEFAULT_BLAZEPOSE_MODEL = (pathlib.Path(__file__).resolve().parents[2] / "blend_assets" / "detector_models"
                           / "blazepose" / "model.json")
MODEL_FORMAT = 1
# a Gaussian's radial 2D error r: median r = sigma * sqrt(2 ln 2); an outlier is r > OUTLIER_SIGMAS * sigma
_RAYLEIGH_MEDIAN = math.sqrt(2.0 * math.log(2.0))
OUTLIER_SIGMAS = 3.5


def mirror_index() -> np.ndarray:
    """(17,) COCO keypoint index of each keypoint's left-right mirror (the nose is its own)."""
    names = list(skeleton.COCO_KEYPOINT_NAMES)
    out = []
    for n in names:
        m = n.replace("left", "#").replace("right", "left").replace("#", "right")
        out.append(names.index(m))
    return np.asarray(out, dtype=np.int64)


def keypoint_classes(in_frame: np.ndarray, visible: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """(N, 17) int: 0 visible, 1 occluded (in frame, hidden), 2 outside the image, -1 behind the camera."""
    in_frame = np.asarray(in_frame, bool)
    visible = np.asarray(visible, bool) & in_frame
    front = np.asarray(depth, np.float64) > MIN_DEPTH_M
    cls = np.where(visible, 0, np.where(in_frame, 1, 2))
    return np.where(front | in_frame, cls, BEHIND).astype(np.int64)


FACE = (0, 1, 2, 3, 4)  # nose, eyes, ears (skeleton.COCO_KEYPOINT_NAMES)
FOUND_FEATURES = ("bias", "truncation", "log_distance_m", "visible_fraction", "face_fraction")


def found_features(in_frame: np.ndarray, visible: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """(N, 5) the person-found model's features (``FOUND_FEATURES``): 1, truncation, log(distance
    [m]), visible fraction, visible fraction of the face keypoints."""
    in_frame = np.asarray(in_frame, bool)
    depth = np.asarray(depth, np.float64)
    trunc = 1.0 - in_frame.mean(1)
    d = np.where(depth > MIN_DEPTH_M, depth, np.nan)
    with np.errstate(all="ignore"):
        dist = np.nanmedian(d, axis=1)
    dist = np.where(np.isfinite(dist), dist, MIN_DEPTH_M)
    shown = np.asarray(visible, bool) & in_frame
    return np.stack([np.ones_like(trunc), trunc, np.log(np.maximum(dist, MIN_DEPTH_M)), shown.mean(1),
                     shown[:, list(FACE)].mean(1)], 1)


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-np.clip(x, -60.0, 60.0)))


@dataclasses.dataclass(frozen=True)
class BlazePoseLikeDetectorModel:
    """The fitted model (module doc). Lengths [m]; ``image_size`` (W, H) and ``hfov_rad`` of the
    camera it was fitted on (the HSR head camera)."""

    found_weights: tuple[float, ...]                 # (5,) over FOUND_FEATURES
    error_m: tuple[float, ...]                       # (17,) visible keypoints' error SD per axis [m]
    class_scale: tuple[float, float, float]          # visible (1), occluded, outside: x error_m
    outlier_rate: tuple[float, float, float]
    outlier_m: tuple[float, float, float]
    swap_rate: float
    confidence_beta: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
    image_size: tuple[int, int] = HSR_IMAGE_SIZE
    hfov_rad: float = HSR_HFOV_RAD
    name: str = "blazepose-like"

    def __post_init__(self):
        if len(self.found_weights) != len(FOUND_FEATURES) or len(self.error_m) != len(skeleton.COCO_KEYPOINT_NAMES):
            raise ValueError(f"BlazePoseLikeDetectorModel: found_weights needs {len(FOUND_FEATURES)} values "
                             f"({', '.join(FOUND_FEATURES)}) and error_m 17")
        for label, vals in (("class_scale", self.class_scale), ("outlier_rate", self.outlier_rate),
                            ("outlier_m", self.outlier_m)):
            if len(vals) != 3 or not all(math.isfinite(v) and v >= 0 for v in vals):
                raise ValueError(f"BlazePoseLikeDetectorModel: {label} needs 3 finite values >= 0, got {vals}")
        if not all(math.isfinite(v) and v > 0 for v in self.error_m):
            raise ValueError(f"BlazePoseLikeDetectorModel: error_m must be > 0, got {self.error_m}")
        if not (0.0 <= self.swap_rate <= 1.0) or not all(0.0 <= r <= 1.0 for r in self.outlier_rate):
            raise ValueError("BlazePoseLikeDetectorModel: swap_rate and outlier_rate must lie in [0, 1]")
        if len(self.confidence_beta) != 3 or not all(len(ab) == 2 and min(ab) > 0 for ab in self.confidence_beta):
            raise ValueError(f"BlazePoseLikeDetectorModel: confidence_beta needs 3 (a, b) > 0, got {self.confidence_beta}")

    @property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics.from_hfov(int(self.image_size[0]), int(self.image_size[1]), float(self.hfov_rad))

    def found_probability(self, in_frame, visible, depth) -> np.ndarray:
        """(N,) the probability that BlazePose finds the person in each view."""
        return _sigmoid(found_features(in_frame, visible, depth) @ np.asarray(self.found_weights))

    def apply(self, keypoints_uv, in_frame, visible, depth, rng: np.random.Generator):
        """(N, 17, 2) px, (N, 17) bool, (N, 17) bool, (N, 17) m -> uv (N, 17, 2) px (0 where not
        detected), detected (N, 17) bool, confidence (N, 17). Every draw is made for every view and
        keypoint, so the output of view i depends on ``rng``'s state and view i only through its
        position in the batch."""
        kp = np.asarray(keypoints_uv, np.float64)
        n, k = kp.shape[:2]
        depth = np.asarray(depth, np.float64)
        cls = keypoint_classes(in_frame, visible, depth)
        found = rng.random(n) < self.found_probability(in_frame, visible, depth)
        swap = rng.random(n) < self.swap_rate
        u_out = rng.random((n, k))
        gauss = rng.standard_normal((n, k, 2))
        conf_u = [rng.beta(a, b, (n, k)) for a, b in self.confidence_beta]

        src = np.where(swap[:, None], mirror_index()[None], np.arange(k)[None])
        rows = np.arange(n)[:, None]
        c = cls[rows, src]
        z = depth[rows, src]
        truth = kp[rows, src]
        cc = np.clip(c, 0, 2)
        sd_m = np.asarray(self.error_m)[src] * np.asarray(self.class_scale)[cc]
        outlier = u_out < np.asarray(self.outlier_rate)[cc]
        sd_m = np.where(outlier, np.asarray(self.outlier_m)[cc], sd_m)
        intr = self.intrinsics
        f = np.array([intr.fx, intr.fy])
        sd_px = sd_m[..., None] * f / np.maximum(z, MIN_DEPTH_M)[..., None]
        uv = truth + sd_px * gauss
        w, h = self.image_size
        in_image = (uv[..., 0] >= -0.5) & (uv[..., 0] <= w - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] <= h - 0.5)
        conf = np.choose(cc, conf_u)
        detected = found[:, None] & (c >= 0) & in_image & (conf > 0)
        return np.where(detected[..., None], uv, 0.0), detected, np.where(detected, conf, 0.0)

    # ------------------------------------------------------------------------------- files
    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["format"] = MODEL_FORMAT
        return d

    @classmethod
    def from_dict(cls, data: dict, source: str = "<model>") -> "BlazePoseLikeDetectorModel":
        if not isinstance(data, dict) or data.get("format") != MODEL_FORMAT:
            raise ValueError(f"{source}: not a BlazePose-like detector model of format {MODEL_FORMAT}")
        names = [f.name for f in dataclasses.fields(cls)]
        missing = [n for n in names if n not in data and n not in ("image_size", "hfov_rad", "name")]
        if missing:
            raise ValueError(f"{source}: missing key(s) {missing}")
        kw = {n: data[n] for n in names if n in data}
        for key in ("found_weights", "error_m", "class_scale", "outlier_rate", "outlier_m", "image_size"):
            if key in kw:
                kw[key] = tuple(kw[key])
        kw["confidence_beta"] = tuple(tuple(ab) for ab in kw["confidence_beta"])
        try:
            return cls(**kw)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{source}: {e}") from None

    @classmethod
    def load(cls, path: str | pathlib.Path = DEFAULT_BLAZEPOSE_MODEL) -> "BlazePoseLikeDetectorModel":
        """The model of ``path`` (a ``model.json`` of ``hmr-studio fit-detector-model``; its
        ``model`` key, or the file itself)."""
        path = pathlib.Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise FileNotFoundError(f"{path}: no BlazePose-like detector model; make one with "
                                    f"`hmr-studio fit-detector-model`") from None
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not JSON ({e})") from None
        return cls.from_dict(data.get("model", data) if isinstance(data, dict) else data, str(path))


# =========================================================================================== fit


@dataclasses.dataclass
class DetectorFitData:
    """N views: the truth and BlazePose's raw output.

    keypoints_uv (N, 17, 2) px true projections; in_frame, visible (N, 17) bool; depth (N, 17) m
    (along the optical axis); found (N,) bool; landmarks_uv (N, 17, 2) px BlazePose's COCO landmarks
    wherever they fall (also outside the image; NaN where not found); landmarks_conf (N, 17) its
    landmark visibility (NaN where not found)."""

    keypoints_uv: np.ndarray
    in_frame: np.ndarray
    visible: np.ndarray
    depth: np.ndarray
    found: np.ndarray
    landmarks_uv: np.ndarray
    landmarks_conf: np.ndarray

    def __len__(self) -> int:
        return int(self.found.shape[0])


def _fit_logistic(X: np.ndarray, y: np.ndarray, l2: float = 1.0, iters: int = 100) -> np.ndarray:
    """Newton-IRLS for P(y) = sigmoid(X w), with a ridge (``l2``: a unit Gaussian prior) on the
    non-bias weights: a few hundred views must not separate perfectly into infinite weights."""
    w = np.zeros(X.shape[1])
    reg = np.full(X.shape[1], l2)
    reg[0] = 1e-6
    for _ in range(iters):
        p = _sigmoid(X @ w)
        g = X.T @ (p - y) + reg * w
        H = (X * (p * (1 - p))[:, None]).T @ X + np.diag(reg)
        step = np.linalg.solve(H, g)
        w = w - step
        if np.abs(step).max() < 1e-10:
            break
    return w


RIDGES = (0.01, 0.03, 0.1, 0.3, 1.0, 3.0)


def choose_ridge(X: np.ndarray, y: np.ndarray, ridges: Sequence[float] = RIDGES, folds: int = 5) -> tuple[float, dict]:
    """The ridge of the person-found logistic with the best held-out log-likelihood over ``folds``
    interleaved folds (view i in fold i mod folds: deterministic); returns it and every ridge's score."""
    scores = {}
    idx = np.arange(len(y))
    for l2 in ridges:
        ll = 0.0
        for k in range(folds):
            test = idx % folds == k
            if test.all() or not test.any():
                continue
            w = _fit_logistic(X[~test], y[~test], l2)
            p = np.clip(_sigmoid(X[test] @ w), 1e-6, 1 - 1e-6)
            ll += float(np.sum(y[test] * np.log(p) + (1 - y[test]) * np.log(1 - p)))
        scores[float(l2)] = ll / len(y)
    best = max(scores, key=lambda k: (scores[k], k))
    return best, scores


def swapped_views(data: DetectorFitData, f: float, ratio: float = 0.5,
                  min_pairs: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """(N,) swapped, (N,) decided: found views whose landmarks match the truth's mirror much better
    than the truth (the summed metric error over the left-right pairs in front of the camera,
    mirrored < ``ratio`` x direct), decided where at least ``min_pairs`` pairs have landmarks."""
    mi = mirror_index()
    pairs = [(a, b) for a, b in enumerate(mi) if a < b]
    front = keypoint_classes(data.in_frame, data.visible, data.depth) >= 0
    swapped = np.zeros(len(data), bool)
    decided = np.zeros(len(data), bool)
    for i in np.flatnonzero(data.found):
        direct = mirrored = 0.0
        used = 0
        for a, b in pairs:
            if not (front[i, a] and front[i, b]) or not np.isfinite(data.landmarks_uv[i, [a, b]]).all():
                continue
            za, zb = data.depth[i, a], data.depth[i, b]
            la, lb = data.landmarks_uv[i, a], data.landmarks_uv[i, b]
            ta, tb = data.keypoints_uv[i, a], data.keypoints_uv[i, b]
            direct += (np.linalg.norm(la - ta) * za + np.linalg.norm(lb - tb) * zb) / f
            mirrored += (np.linalg.norm(la - tb) * zb + np.linalg.norm(lb - ta) * za) / f
            used += 1
        decided[i] = used >= min_pairs
        swapped[i] = decided[i] and mirrored < ratio * direct
    return swapped, decided


def _beta_moments(x: np.ndarray) -> tuple[float, float]:
    x = np.clip(np.asarray(x, np.float64), 1e-4, 1 - 1e-4)
    if x.size < 2:
        return (1.0, 1.0)
    m, v = float(x.mean()), float(x.var())
    v = min(max(v, 1e-6), m * (1 - m) * 0.999)
    s = m * (1 - m) / v - 1.0
    return (max(m * s, 1e-3), max((1 - m) * s, 1e-3))


def _rayleigh_mixture(r: np.ndarray, base: np.ndarray, group: np.ndarray, num_groups: int, min_n: int,
                      iters: int = 300) -> dict:
    """EM for radial 2D errors ``r`` (M,) [m]: with probability 1 - q a Gaussian whose SD per axis
    is ``base[i] * theta[group[i]]`` (groups with fewer than ``min_n`` errors share the pooled
    theta), with probability q an outlier of SD ``outlier`` [m]. Returns {"theta": (G,), "rate",
    "outlier"}."""
    r = np.asarray(r, np.float64)
    base = np.asarray(base, np.float64)
    if r.size == 0:
        return {"theta": np.full(num_groups, 0.05), "rate": 0.0, "outlier": 0.0}
    x = r / base
    own = np.bincount(group, minlength=num_groups) >= min_n

    def theta_of(w):
        pooled = math.sqrt(max(float((w * x ** 2).sum() / (2 * max(w.sum(), 1e-12))), 1e-12))
        num = np.bincount(group, w * x ** 2, minlength=num_groups)
        den = np.bincount(group, w, minlength=num_groups)
        th = np.sqrt(np.maximum(num / np.maximum(2 * den, 1e-12), 1e-12))
        return np.where(own & (den > 1.0), th, pooled)

    theta = np.full(num_groups, float(np.median(x) / _RAYLEIGH_MEDIAN))
    sd_out, q = 10.0 * float(np.median(r) / _RAYLEIGH_MEDIAN) + 1e-9, 0.05
    for _ in range(iters):
        s_in = base * theta[group]
        ll_in = np.log(np.maximum(r, 1e-12) / s_in ** 2) - r ** 2 / (2 * s_in ** 2) + math.log(1 - q)
        ll_out = np.log(np.maximum(r, 1e-12) / sd_out ** 2) - r ** 2 / (2 * sd_out ** 2) + math.log(q)
        resp = 1.0 / (1.0 + np.exp(np.clip(ll_in - ll_out, -60, 60)))
        q_new = float(np.clip(resp.mean(), 1e-4, 0.5))
        sd_out_new = math.sqrt(max(float((resp * r ** 2).sum() / (2 * max(resp.sum(), 1e-12))), 1e-12))
        theta_new = theta_of(1.0 - resp)
        done = abs(q_new - q) < 1e-8 and np.allclose(theta_new, theta, rtol=1e-8)
        # the outlier component stays the wider one
        q, theta = q_new, theta_new
        sd_out = max(sd_out_new, 1.5 * float((base * theta[group]).max()))
        if done:
            break
    return {"theta": theta, "rate": q, "outlier": sd_out}


def fit_blazepose_like(data: DetectorFitData, image_size: tuple[int, int] = HSR_IMAGE_SIZE,
                       hfov_rad: float = HSR_HFOV_RAD, min_per_keypoint: int = 8) -> tuple[BlazePoseLikeDetectorModel, dict]:
    """Fit the model to ``data``; returns it and the fit's statistics (counts per class, the
    found rate by distance and truncation bin, per-keypoint errors in px and m)."""
    if len(data) == 0 or not data.found.any():
        raise ValueError("fit_blazepose_like: no view in which BlazePose found the person: nothing to fit")
    intr = Intrinsics.from_hfov(int(image_size[0]), int(image_size[1]), float(hfov_rad))
    f = float(intr.fx)
    X = found_features(data.in_frame, data.visible, data.depth)
    ridge, ridge_scores = choose_ridge(X, data.found.astype(np.float64))
    w = _fit_logistic(X, data.found.astype(np.float64), ridge)

    swap, decided = swapped_views(data, f)
    mi = mirror_index()
    lm = np.where(swap[:, None, None], data.landmarks_uv[:, mi], data.landmarks_uv)
    conf = np.where(swap[:, None], data.landmarks_conf[:, mi], data.landmarks_conf)
    cls = keypoint_classes(data.in_frame, data.visible, data.depth)
    fnd = data.found[:, None] & (cls >= 0) & np.isfinite(lm).all(-1)
    r_m = np.linalg.norm(lm - data.keypoints_uv, axis=-1) * np.maximum(data.depth, MIN_DEPTH_M) / f  # (N, 17)

    error_m, scale, o_rate, o_m, beta, counts = None, [], [], [], [], {}
    for c, name in enumerate(KEYPOINT_CLASSES):
        m = fnd & (cls == c)
        counts[name] = int(m.sum())
        kidx = np.nonzero(m)[1]
        if c == 0:
            fit = _rayleigh_mixture(r_m[m], np.ones(len(kidx)), kidx, r_m.shape[1], min_per_keypoint)
            error_m = np.maximum(fit["theta"], 1e-3)
            scale.append(1.0)
        elif m.sum() >= min_per_keypoint:
            fit = _rayleigh_mixture(r_m[m], error_m[kidx], np.zeros(len(kidx), np.int64), 1, min_per_keypoint)
            scale.append(max(float(fit["theta"][0]), 1e-3))
        else:  # too few to say: wide, and as often wrong as the visible ones
            fit = {"rate": o_rate[0], "outlier": o_m[0]}
            scale.append(3.0)
        o_rate.append(float(fit["rate"]))
        o_m.append(float(fit["outlier"]))
        beta.append(_beta_moments(conf[m]) if m.any() else (1.0, 1.0))
    model = BlazePoseLikeDetectorModel(
        found_weights=tuple(float(v) for v in w), error_m=tuple(float(v) for v in error_m),
        class_scale=tuple(scale), outlier_rate=tuple(o_rate), outlier_m=tuple(o_m),
        swap_rate=float(swap[decided].mean()) if decided.any() else 0.0, confidence_beta=tuple(beta),
        image_size=(int(image_size[0]), int(image_size[1])), hfov_rad=float(hfov_rad),
    )
    stats = fit_statistics(data, model, swap, r_m, cls, fnd)
    stats["keypoints"] = counts
    stats["found_ridge"] = {"chosen": ridge, "heldout_loglik_per_view": ridge_scores}
    return model, stats


def _bins(values: np.ndarray, found: np.ndarray, p: np.ndarray, edges: Sequence[float]) -> list[dict]:
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (values >= lo) & (values < hi)
        out.append({"range": [float(lo), float(hi)], "views": int(m.sum()),
                    "found_rate": None if not m.any() else float(found[m].mean()),
                    "model_found_rate": None if not m.any() else float(p[m].mean())})
    return out


def fit_statistics(data: DetectorFitData, model: BlazePoseLikeDetectorModel, swap: np.ndarray, r_m: np.ndarray,
                   cls: np.ndarray, fnd: np.ndarray) -> dict:
    """What the data say, beside what the model says (for the report and docs)."""
    X = found_features(data.in_frame, data.visible, data.depth)
    dist = np.exp(X[:, 2])
    trunc = X[:, 1]
    p = model.found_probability(data.in_frame, data.visible, data.depth)
    f = model.intrinsics.fx
    r_px = r_m * f / np.maximum(data.depth, MIN_DEPTH_M)
    per_kp = {}
    for k, name in enumerate(skeleton.COCO_KEYPOINT_NAMES):
        row = {}
        for c, cname in enumerate(KEYPOINT_CLASSES):
            m = fnd[:, k] & (cls[:, k] == c)
            row[cname] = {"n": int(m.sum()),
                          "median_px": None if not m.any() else float(np.median(r_px[m, k])),
                          "median_m": None if not m.any() else float(np.median(r_m[m, k])),
                          "mean_confidence": None if not m.any() else float(np.nanmean(data.landmarks_conf[m, k]))}
        per_kp[name] = row
    return {
        "views": len(data), "found": int(data.found.sum()), "found_rate": float(data.found.mean()),
        "model_found_rate": float(p.mean()),
        "swapped_views": int(swap.sum()),
        "found_by_distance_m": _bins(dist, data.found, p, [0.0, 0.6, 0.8, 1.0, 1.3, 1.7, 2.2, 10.0]),
        "found_by_truncation": _bins(trunc, data.found, p, [0.0, 0.01, 0.15, 0.3, 0.5, 0.75, 1.01]),
        "per_keypoint": per_kp,
    }


def blazepose_training_data(cfg, path: str | pathlib.Path = DEFAULT_BLAZEPOSE_MODEL):
    """``cfg`` (a ``TrainingDataConfig``) with BlazePose in the simulated detector's place: the
    BlazePose-like model of ``path`` and, for the mask, the selfie segmenter's measured share of
    images without a usable mask (``statistics.segmenter.missing_rate`` of the same file, when it
    is higher than ``cfg``'s ``mask_missing_probability``); the mask's other errors stay the
    simulated segmenter's (docs/detectors.md)."""
    model = BlazePoseLikeDetectorModel.load(path)
    data = json.loads(pathlib.Path(path).read_text())
    seg = (data.get("statistics") or {}).get("segmenter") or {} if isinstance(data, dict) else {}
    missing = float(seg.get("missing_rate") or 0.0)
    return dataclasses.replace(cfg, detector=model,
                               mask_missing_probability=max(float(cfg.mask_missing_probability), missing))
