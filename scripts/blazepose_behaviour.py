"""What BlazePose really does on the studio's Cycles renders: the data behind a BlazePose-like
detector model for the learned estimator's training data (issue 11).

    hmr-studio generate --out DATA --num 300            # Cycles renders with exact keypoint labels
    .venv/bin/python scripts/blazepose_behaviour.py DATA --out blazepose_behaviour.npz

For every sample of a ``generate`` dataset, the real BlazePose (mediapipe's pretrained model, the
``blazepose`` extra) is run on ``rgb.png``; per sample and COCO keypoint it records the truth (pixel
position, in frame, occluded) and what BlazePose reported (pixel position, confidence, whether it
found a person), plus the view's truncation, occlusion and camera distance. Then it prints what a
detector model needs: the person-found rate against truncation and distance, the per-keypoint
pixel error of visible keypoints, the left-right swap rate, and how often (and how far off)
BlazePose reports occluded or out-of-frame keypoints with confidence. Resumable: samples already
in ``--out`` are kept. Nothing here feeds an estimator the ground truth: it describes a detector.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from pipeline.body import skeleton  # noqa: E402
from pipeline.camera import Camera, Intrinsics  # noqa: E402
from pipeline.files import atomic_write_with  # noqa: E402
from pipeline.sensing.world import Observation  # noqa: E402

NAMES = skeleton.COCO_KEYPOINT_NAMES
# COCO left/right pairs (index of the mirror keypoint)
MIRROR = [NAMES.index(n.replace("left", "#").replace("right", "left").replace("#", "right")) for n in NAMES]


def collect(data: pathlib.Path, out: pathlib.Path) -> dict[str, np.ndarray]:
    import cv2

    from pipeline.sensing.blazepose import BlazePoseDetector

    done: dict[str, np.ndarray] = dict(np.load(out)) if out.exists() else {}
    have = set(done.get("sample", np.zeros(0, int)).tolist())
    rows: dict[str, list] = {k: list(v) for k, v in done.items()}
    det = BlazePoseDetector()
    try:
        for d in sorted((data / "samples").iterdir()):
            if not d.name.isdigit() or int(d.name) in have:
                continue
            gt = np.load(d / "gt.npz")
            labels = json.loads((d / "labels.json").read_text())
            bgr = cv2.imread(str(d / "rgb.png"), cv2.IMREAD_COLOR)
            if bgr is None:
                continue
            rgb = bgr[:, :, ::-1].copy()
            h, w = rgb.shape[:2]
            K = np.asarray(gt["K"], dtype=np.float64)
            cam = Camera(Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], w, h), np.asarray(gt["world_from_camera"]))
            found = det.detect(Observation(rgb=rgb, camera=cam))
            for k, v in {
                "sample": int(d.name), "person_found": bool(found.person_found),
                "uv_true": np.asarray(gt["keypoints2d"], np.float64), "in_frame": np.asarray(gt["keypoints_in_frame"]),
                "occluded": np.asarray(gt["keypoints_occluded"]), "uv_det": found.keypoints_uv,
                "confidence": found.confidence, "truncation": float(gt["truncation"]),
                "occlusion": float(gt["occlusion"]), "distance_m": float(labels["view"]["distance_m"]),
                "support": labels.get("support", ""),
            }.items():
                rows.setdefault(k, []).append(v)
            arrays = {k: np.asarray(v) for k, v in rows.items()}
            atomic_write_with(out, lambda f: np.savez(f, **arrays))
            print(f"{d.name}: person found {found.person_found}, {int((found.confidence > 0).sum())} keypoints", flush=True)
    finally:
        det.close()
    return {k: np.asarray(v) for k, v in rows.items()}


def summarise(r: dict[str, np.ndarray]) -> dict:
    """The detector model's numbers (see the module docstring)."""
    n = len(r["sample"])
    found = r["person_found"].astype(bool)
    conf = r["confidence"]
    det = conf > 0
    visible = r["in_frame"] & ~r["occluded"]
    err = np.linalg.norm(r["uv_det"] - r["uv_true"], axis=-1)
    mirror_err = np.linalg.norm(r["uv_det"] - r["uv_true"][:, MIRROR], axis=-1)
    pairs = np.array([i != m for i, m in enumerate(MIRROR)])
    vis_det = visible & det
    out = {"samples": int(n), "person_found_rate": float(found.mean()) if n else None}
    bins = [(0.0, 0.2), (0.2, 0.4), (0.4, 0.6), (0.6, 1.01)]
    out["person_found_by_truncation"] = {f"{a:.1f}-{b:.1f}": float(found[(r['truncation'] >= a) & (r['truncation'] < b)].mean())
                                         for a, b in bins if ((r["truncation"] >= a) & (r["truncation"] < b)).any()}
    dbins = [(0.0, 0.6), (0.6, 0.9), (0.9, 1.2), (1.2, 9.0)]
    out["person_found_by_distance_m"] = {f"{a:.1f}-{b:.1f}": float(found[(r['distance_m'] >= a) & (r['distance_m'] < b)].mean())
                                         for a, b in dbins if ((r["distance_m"] >= a) & (r["distance_m"] < b)).any()}
    if vis_det.any():
        out["visible_detected_rate"] = float(vis_det.sum() / max(1, (visible & found[:, None]).sum()))
        out["visible_error_px_median"] = float(np.median(err[vis_det]))
        out["visible_error_px_p90"] = float(np.percentile(err[vis_det], 90))
        sw = vis_det & pairs[None] & (mirror_err < 0.5 * err)
        out["left_right_swap_rate"] = float(sw.sum() / max(1, (vis_det & pairs[None]).sum()))
    hidden = (~visible) & found[:, None]
    if hidden.any():
        out["hidden_reported_rate"] = float((hidden & det).sum() / hidden.sum())
        hd = hidden & det & r["in_frame"]
        if hd.any():
            out["hidden_in_frame_error_px_median"] = float(np.median(err[hd]))
        out["hidden_reported_confidence_mean"] = float(conf[hidden & det].mean()) if (hidden & det).any() else None
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", help="a `hmr-studio generate` dataset folder")
    ap.add_argument("--out", required=True, help="the records (.npz); reruns add the samples not yet in it")
    args = ap.parse_args(argv)
    data, out = pathlib.Path(args.data), pathlib.Path(args.out)
    if not (data / "samples").is_dir():
        print(f"blazepose_behaviour: error: {data} is not a generate dataset (no samples/)", file=sys.stderr)
        return 2
    rec = collect(data, out)
    print(json.dumps(summarise(rec), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
