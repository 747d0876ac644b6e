"""``hmr-studio fit-detector-model``: fit the BlazePose-like detector model to what BlazePose does
on the Cycles renders of a ``generate`` dataset (docs/detectors.md, "The BlazePose-like model").

    DIR/model.json        the model (``pipeline.estimation.detector_models``), its data, the fit's statistics
    DIR/detections.npz    BlazePose's raw COCO landmarks per image (a rerun resumes from them)
    DIR/truth.npz         the labels the fit read (so ``refit_folder(DIR)`` redoes the fit without the images)
    DIR/fit.png           found rate against distance and truncation, data and model; per-keypoint errors

Needs the ``blazepose`` extra (mediapipe). The dataset's exact labels (``labels.npz``) are the
truth; BlazePose sees only ``rgb.png``.
"""
from __future__ import annotations

import hashlib
import io
import json
import pathlib
import sys
import time

import numpy as np

DETECTIONS_FORMAT = 2
SAVE_EVERY = 20
MASK_GRID = (16, 12)     # the flow's coarse mask (pipeline.estimation.flow.mask_cells)
MASK_MIN_PIXELS = 300    # a person of fewer pixels is "nobody" (as the simulated segmenter says)
# per image: mask IoU, segmenter pixels, true person pixels, cell disagreement, cells of the truth's person
MASK_STATS = ("iou", "pixels", "true_pixels", "cell_error", "true_cells")


def add_parser(sub) -> None:
    p = sub.add_parser("fit-detector-model",
                       help="fit the BlazePose-like detector model to BlazePose's output on a generate dataset")
    p.add_argument("--dataset", required=True, action="append",
                   help="a finished `hmr-studio generate` folder (with rgb.png); repeat to fit on several")
    p.add_argument("--out", required=True, help="output folder (model.json, detections.npz, fit.png; reruns resume)")
    p.set_defaults(func=cmd_fit_detector_model)


def _fail(msg: str) -> int:
    print(f"hmr-studio: error: {msg}", file=sys.stderr)
    return 2


HUMAN_ID = 1  # the person's id in a sample's instance.png (docs/generate.md)
_LABEL_KEYS = ("imgname", "keypoints2d", "keypoints_in_frame", "keypoints_occluded", "keypoints3d_cam", "cam_int")


def load_truth(dataset: pathlib.Path) -> dict:
    """The labels the fit needs from ``dataset/labels.npz``; one ValueError naming what is wrong."""
    path = dataset / "labels.npz"
    if not path.is_file():
        raise ValueError(f"--dataset: {path} not found (a finished `hmr-studio generate` folder has it)")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in _LABEL_KEYS if k not in z.files]
            if missing:
                raise ValueError(f"--dataset: {path} lacks {missing}")
            out = {k: z[k] for k in _LABEL_KEYS}
    except (OSError, ValueError) as e:
        if isinstance(e, ValueError) and str(e).startswith("--dataset"):
            raise
        raise ValueError(f"--dataset: {path} cannot be read ({e})") from None
    if len(out["imgname"]) == 0:
        raise ValueError(f"--dataset: {path} has no samples")
    names = [str(n) for n in out["imgname"].tolist()]
    not_rgb = next((n for n in names if pathlib.PurePosixPath(n).name != "rgb.png"), None)
    if not_rgb is not None:
        raise ValueError(f"--dataset: {dataset} holds no Cycles renders (its first image is {not_rgb!r}: a render-free "
                         "dataset, made with --no-rgb); BlazePose needs rgb.png: generate it without --no-rgb")
    out["digest"] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def combine(truths: list[dict]) -> dict:
    """Several datasets' labels as one: image names become ``"<k>:<imgname>"`` (k: the dataset's
    position on the command line); ``digest`` covers them all."""
    out = {"imgname": np.concatenate([np.char.add(f"{k}:", t["imgname"]) for k, t in enumerate(truths)])}
    for key in _LABEL_KEYS[1:]:
        out[key] = np.concatenate([t[key] for t in truths])
    out["digests"] = [t["digest"] for t in truths]
    out["views"] = [len(t["imgname"]) for t in truths]
    out["digest"] = hashlib.sha256("".join(out["digests"]).encode()).hexdigest()
    return out


def _read_detections(path: pathlib.Path, names: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """name -> ((17, 3) landmarks (u, v, visibility), NaN rows where nobody was found; (5,) the
    segmenter's ``MASK_STATS``); {} if none saved."""
    if not path.is_file():
        return {}
    with np.load(path, allow_pickle=False) as z:
        if int(z["format"]) != DETECTIONS_FORMAT:
            return {}
        known = set(names.tolist())
        return {str(n): (z["landmarks"][i], z["mask"][i]) for i, n in enumerate(z["imgname"]) if str(n) in known}


def _write_detections(files, path: pathlib.Path, done: dict) -> None:
    names = sorted(done)
    buf = io.BytesIO()
    np.savez_compressed(buf, format=np.int64(DETECTIONS_FORMAT), imgname=np.array(names, dtype="<U128"),
                        landmarks=np.stack([done[n][0] for n in names]) if names else np.zeros((0, 17, 3)),
                        mask=np.stack([done[n][1] for n in names]) if names else np.zeros((0, len(MASK_STATS))),
                        mask_stats=np.array(MASK_STATS))
    files.atomic_write_bytes(path, buf.getvalue())


def mask_statistics(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(5,) ``MASK_STATS`` of a segmenter's (H, W) bool mask against the true person mask."""
    from pipeline.estimation.flow import mask_cells

    inter = np.count_nonzero(pred & truth)
    union = np.count_nonzero(pred | truth)
    cp, ct = mask_cells(pred, MASK_GRID), mask_cells(truth, MASK_GRID)
    return np.array([inter / union if union else 1.0, pred.sum(), truth.sum(), np.mean(cp != ct), ct.sum()],
                    np.float64)


def cmd_fit_detector_model(args) -> int:
    from pipeline import files

    datasets = [pathlib.Path(d) for d in args.dataset]
    try:
        truth = combine([load_truth(d) for d in datasets])
    except ValueError as e:
        return _fail(str(e))
    from pipeline.sensing.blazepose import COCO_FROM_BLAZEPOSE, INSTALL_HINT, mediapipe_available

    if not mediapipe_available():
        return _fail(f"fit-detector-model runs BlazePose, which needs the blazepose extra: {INSTALL_HINT}")
    identity = hashlib.sha256(json.dumps({"labels": truth["digest"], "format": DETECTIONS_FORMAT}).encode()).hexdigest()
    try:
        claim = files.claim_output_dir(args.out, "fit-detector-model", identity)
    except files.OutputDirError as e:
        return _fail(str(e))
    out = claim.path
    with claim:
        from pipeline.sensing.blazepose import BlazePoseDetector
        from PIL import Image

        buf = io.BytesIO()
        np.savez_compressed(buf, **{k: truth[k] for k in _LABEL_KEYS})
        files.atomic_write_bytes(out / "truth.npz", buf.getvalue())
        names = truth["imgname"]
        done = _read_detections(out / "detections.npz", names)
        todo = [n for n in names.tolist() if n not in done]
        print(f"fit-detector-model: {len(names)} images, {len(done)} already detected, {len(todo)} to run")
        t0 = time.perf_counter()
        with BlazePoseDetector() as det:
            for j, name in enumerate(todo, 1):
                k, _, rel = name.partition(":")
                img = datasets[int(k)] / rel
                inst = img.parent / "instance.png"
                try:
                    rgb = np.asarray(Image.open(img).convert("RGB"))
                    person = np.asarray(Image.open(inst)) == HUMAN_ID
                except OSError as e:
                    return _fail(f"--dataset: {e.filename or img} cannot be read ({e})")
                lm = det.landmarks(rgb)
                seg = det.segmenter.scores(rgb) > det.segmenter.threshold
                done[name] = (np.full((17, 3), np.nan) if lm is None else lm[COCO_FROM_BLAZEPOSE][:, [0, 1, 3]],
                              mask_statistics(seg, person))
                if j % SAVE_EVERY == 0 or j == len(todo):
                    _write_detections(files, out / "detections.npz", done)
        if todo:
            print(f"fit-detector-model: BlazePose on {len(todo)} images in {time.perf_counter() - t0:.1f} s")
        try:
            model, stats, _ = fit_from(truth, done)
            stats["segmenter"] = segmenter_statistics(np.stack([done[n][1] for n in names.tolist()]))
        except ValueError as e:
            return _fail(f"--dataset {', '.join(map(str, datasets))}: {e}")
        _write_figure(files, out / "fit.png", model, stats)
        record = {
            "model": model.to_dict(),
            "data": {
                "datasets": [{"path": str(d), "labels_sha256": h, "views": int(n), "generate_config": _generate_config(d)}
                             for d, h, n in zip(datasets, truth["digests"], truth["views"])],
                "views": len(names),
                "what": "BlazePose (mediapipe 0.10.21, pose_landmark_full, static images, detection and presence "
                        "thresholds 0.5) on the dataset's Cycles renders (rgb.png), against its exact labels",
            },
            "statistics": stats,
        }
        files.atomic_write_text(out / "model.json", json.dumps(record, indent=1))
    print(f"fit-detector-model: {stats['found']}/{stats['views']} views with a person found "
          f"(model: {stats['model_found_rate']:.2f}); {stats['swapped_views']} left-right swapped; "
          f"visible keypoint error median {np.median(model.error_m) * 100:.1f} cm; wrote {out / 'model.json'}")
    return 0


def segmenter_statistics(m: np.ndarray) -> dict:
    """What the selfie segmenter does on the renders (``m``: (N, 5) ``MASK_STATS``): the share of
    images where it finds nobody (fewer than ``MASK_MIN_PIXELS``) or a mask of IoU < 0.1 although
    the person shows ``MASK_MIN_PIXELS`` or more ("missing": the training data's
    ``mask_missing_probability``), IoU and the flow grid's cell disagreement otherwise."""
    shown = m[:, 2] >= MASK_MIN_PIXELS
    missing = shown & ((m[:, 1] < MASK_MIN_PIXELS) | (m[:, 0] < 0.1))
    ok = shown & ~missing
    return {
        "images": int(len(m)), "person_shown": int(shown.sum()), "missing": int(missing.sum()),
        "missing_rate": float(missing.sum() / max(shown.sum(), 1)),
        "iou_median_when_found": float(np.median(m[ok, 0])) if ok.any() else None,
        "cell_error_mean_when_found": float(m[ok, 3].mean()) if ok.any() else None,
        "grid": list(MASK_GRID),
    }


def refit_folder(folder: str | pathlib.Path):
    """(model, statistics, DetectorFitData) of an output folder's ``truth.npz`` and ``detections.npz``."""
    folder = pathlib.Path(folder)
    with np.load(folder / "truth.npz", allow_pickle=False) as z:
        truth = {k: z[k] for k in _LABEL_KEYS}
    return fit_from(truth, _read_detections(folder / "detections.npz", truth["imgname"]))


def _generate_config(dataset: pathlib.Path):
    p = dataset / "generate.yaml"
    return p.read_text() if p.is_file() else None


def fit_from(truth: dict, detections: dict[str, np.ndarray]):
    """(model, statistics, DetectorFitData) from the labels and the per-image landmarks."""
    from pipeline.estimation.detector_models import DetectorFitData, fit_blazepose_like

    names = truth["imgname"].tolist()
    lm = np.stack([detections[n][0] for n in names])
    K = truth["cam_int"]
    if not (np.allclose(K, K[:1]) and np.isclose(K[0, 0, 0], K[0, 1, 1])):
        raise ValueError("fit-detector-model: the dataset's views must share one camera (square pixels)")
    in_frame = truth["keypoints_in_frame"].astype(bool)
    data = DetectorFitData(
        keypoints_uv=truth["keypoints2d"].astype(np.float64), in_frame=in_frame,
        visible=in_frame & ~truth["keypoints_occluded"].astype(bool),
        depth=truth["keypoints3d_cam"][..., 2].astype(np.float64), found=np.isfinite(lm[:, :, 0]).all(1),
        landmarks_uv=lm[..., :2], landmarks_conf=lm[..., 2],
    )
    w = int(round(2 * (K[0, 0, 2] + 0.5)))
    h = int(round(2 * (K[0, 1, 2] + 0.5)))
    hfov = float(2 * np.arctan(w / (2 * K[0, 0, 0])))
    model, stats = fit_blazepose_like(data, image_size=(w, h), hfov_rad=hfov)
    return model, stats, data


def _write_figure(files, path: pathlib.Path, model, stats) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.body import skeleton

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    for a, key, label in ((ax[0], "found_by_distance_m", "distance (median keypoint depth) [m]"),
                          (ax[1], "found_by_truncation", "truncation (keypoints outside the image)")):
        rows = [r for r in stats[key] if r["views"]]
        x = [0.5 * (r["range"][0] + min(r["range"][1], 3.0 if "distance" in key else 1.0)) for r in rows]
        a.plot(x, [r["found_rate"] for r in rows], "o-", label="BlazePose on the renders")
        a.plot(x, [r["model_found_rate"] for r in rows], "s--", label="the fitted model")
        for xi, r in zip(x, rows):
            a.annotate(str(r["views"]), (xi, r["found_rate"]), textcoords="offset points", xytext=(3, 4), fontsize=7)
        a.set_xlabel(label)
        a.set_ylabel("person found")
        a.set_ylim(-0.03, 1.03)
        a.legend(fontsize=8)
    names = skeleton.COCO_KEYPOINT_NAMES
    y = np.arange(len(names))
    for c, (cls, mk) in enumerate((("visible", "o"), ("occluded", "^"), ("outside", "x"))):
        med = [stats["per_keypoint"][n][cls]["median_m"] for n in names]
        ax[2].plot([np.nan if m is None else 100 * m for m in med], y, mk, label=f"{cls} (median)")
    ax[2].plot(100 * np.asarray(model.error_m) * np.sqrt(2 * np.log(2)), y, "k|", ms=10, label="model, visible")
    ax[2].set_yticks(y, names, fontsize=7)
    ax[2].invert_yaxis()
    ax[2].set_xscale("log")
    ax[2].set_xticks([1, 3, 10, 30, 100], ["1", "3", "10", "30", "100"])
    ax[2].minorticks_off()
    ax[2].set_xlabel("keypoint error at its depth [cm]")
    ax[2].legend(fontsize=7)
    fig.suptitle(f"BlazePose on {stats['views']} Cycles renders: {stats['found']} found, "
                 f"{stats['swapped_views']} left-right swapped")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    files.atomic_write_bytes(path, buf.getvalue())
