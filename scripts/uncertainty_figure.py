"""Figure: the truncated 0.7 m front view of the standing preset, its image-plane evidence, and
sigma_mesh (paper eq. 4) as a heat map on the ML body seen from the front and the side.

    .venv/bin/python scripts/uncertainty_figure.py --out /tmp/uncertainty.png [--scene standing --view front]

Drawn with OpenCV (no matplotlib in the venv). Left: the simulated silhouette (grey), detected
keypoints (green, radius ~ confidence) and the ML fit's projected keypoints (red crosses). Middle
and right: ML mesh vertices, orthographic, coloured by the RMS spread sqrt(sigma_mesh) [cm]
(turbo colour map, scale bar at the bottom).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.body import skeleton  # noqa: E402
from pipeline.body.model import BodyModel  # noqa: E402
from pipeline.estimation.estimator import CameraEstimator  # noqa: E402
from pipeline.scene.resolve import resolve_scene  # noqa: E402
from pipeline.scene.spec import load_scene  # noqa: E402
from pipeline.sensing.simulated_detector import SimulatedDetector, observation_evidence  # noqa: E402
from pipeline.scene.sim_world import SimWorld  # noqa: E402
from pipeline.estimation.uncertainty import uncertainty  # noqa: E402

PANEL = 480


def _evidence_panel(ev, model, dist) -> np.ndarray:
    h, w = ev.silhouette.shape
    img = np.full((h, w, 3), 30, np.uint8)
    img[ev.silhouette] = (110, 110, 110)
    with torch.no_grad():
        kp = model(dist.ml).keypoints[0].double().numpy()
    uv, _ = ev.camera.project(kp)
    det = ev.detection
    for k in range(17):
        if det.confidence[k] > 0:
            c = tuple(int(a) for a in det.keypoints_uv[k].round())
            cv2.circle(img, c, int(3 + 6 * det.confidence[k]), (80, 220, 80), 2, cv2.LINE_AA)
        if np.isfinite(uv[k]).all() and -1e4 < uv[k].min() and uv[k].max() < 1e4:
            c = tuple(int(a) for a in uv[k].round())
            cv2.drawMarker(img, c, (60, 60, 230), cv2.MARKER_CROSS, 12, 2)
    cv2.putText(img, f"{det.detector}: {det.message}", (8, h - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.putText(img, "green: detections  red: ML fit", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return cv2.resize(img, (int(w * PANEL / h), PANEL))


def _mesh_panel(verts, std_cm, axes, depth_axis, depth_sign, vmax, title) -> np.ndarray:
    img = np.full((PANEL, PANEL, 3), 255, np.uint8)
    p = verts[:, axes]
    lo, hi = p.min(0), p.max(0)
    s = 0.9 * PANEL / (hi - lo).max()
    centre = (lo + hi) / 2
    px = ((p - centre) * s + PANEL / 2)
    px[:, 1] = PANEL - px[:, 1]  # z up
    order = np.argsort(depth_sign * verts[:, depth_axis])  # far first (painter's algorithm)
    val = np.clip(std_cm / vmax, 0, 1)
    colours = cv2.applyColorMap((val * 255).astype(np.uint8)[:, None], cv2.COLORMAP_TURBO)[:, 0]
    for i in order:
        cv2.circle(img, (int(px[i, 0]), int(px[i, 1])), 2, tuple(int(c) for c in colours[i]), -1)
    cv2.putText(img, title, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def _colour_bar(width, vmax) -> np.ndarray:
    bar = np.full((50, width, 3), 255, np.uint8)
    ramp = np.linspace(0, 255, width - 80).astype(np.uint8)[None, :]
    bar[10:30, 40:-40] = cv2.applyColorMap(np.repeat(ramp, 20, 0), cv2.COLORMAP_TURBO)
    cv2.putText(bar, "0", (25, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    cv2.putText(bar, f"{vmax:.0f} cm", (width - 75, 45), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    cv2.putText(bar, "RMS spread sqrt(sigma_mesh) of the vertex over 64 samples", (40, 45), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    return bar


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("--scene", default="standing")
    ap.add_argument("--view", default="front")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--support-hint", default=None, choices=[None, "floor"])
    args = ap.parse_args(argv)

    model = BodyModel()
    spec = load_scene(args.scene)
    spec = dataclasses.replace(spec, robot=dataclasses.replace(spec.robot, enabled=False))
    r = resolve_scene(spec, model)
    obs = SimWorld(r, model).ground_truth(r.cameras[args.view])
    ev = observation_evidence(obs, SimulatedDetector(seed=args.seed))
    est = CameraEstimator(model)
    t = time.perf_counter()
    dist = est.fit(ev, support_hint=args.support_hint)
    t_fit = time.perf_counter() - t
    t = time.perf_counter()
    u = uncertainty(model, dist)
    t_unc = time.perf_counter() - t
    std_cm = u.vertex_std * 100
    with torch.no_grad():
        v = model(dist.ml).vertices[0].double().numpy()
    vmax = float(np.percentile(std_cm, 99))
    left = _evidence_panel(ev, model, dist)
    # the person faces world -Y: front view looks along +Y (x right), side view along -X (y right)
    front = _mesh_panel(v, std_cm, [0, 2], 1, -1, vmax, "ML body, front")
    side = _mesh_panel(v, std_cm, [1, 2], 0, 1, vmax, "ML body, side (faces left)")
    top = np.concatenate([left, front, side], 1)
    fig = np.concatenate([top, _colour_bar(top.shape[1], vmax)], 0)
    parts = u.part_std(model.vertex_parts)
    text = "  ".join(f"{k} {parts[k] * 100:.1f}" for k in ("head", "torso", "pelvis", "thigh.L", "shin.L", "foot.L", "foot.R"))
    foot = np.full((28, fig.shape[1], 3), 255, np.uint8)
    cv2.putText(foot, f"spread per part [cm]: {text}   fit {t_fit:.1f} s", (8, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    fig = np.concatenate([fig, foot], 0)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(args.out, fig)
    ids = skeleton.BODY_PART_IDS
    feet = np.isin(model.vertex_parts, [ids["foot.L"], ids["foot.R"]])
    torso = np.isin(model.vertex_parts, [ids["torso"], ids["pelvis"]])
    ratio = np.sqrt(u.vertex_var[feet].mean() / u.vertex_var[torso].mean())
    print(f"wrote {args.out}: fit {t_fit:.2f} s, sigma_mesh {t_unc:.2f} s, feet/torso RMS spread ratio {ratio:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
