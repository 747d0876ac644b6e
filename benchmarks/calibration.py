"""Calibration of the estimators on held-out synthetic views (no Blender, no ground truth to the
estimator): e²/σ², coverage, Spearman(σ, error), min-of-S (pipeline/evaluation/calibration.py).

The views are drawn by ``pipeline.estimation.training_data.TrainingDataGenerator`` from the test
poses only (``pipeline.body.pose_library.held_out_poses()``, with ``sample_pose``'s noise; the
suites' supports 4 : 3 : 3, their distances, occluders and the simulated detector model), one view
per body. Each view's ``Evidence`` is what a robot has: a ``Detection2D`` from the batch's
simulated detections and the ``Camera`` (intrinsics, and a ``world_from_camera`` with the view's
height, pitch and roll from the kinematics; its yaw and floor position are arbitrary, so the
world frame is the camera's own, rotated to be level). No mask (with ``--mask``: the batch's coarse
person mask, as the training data give it — the segmenter's errors at 16 x 12 cells — drawn as an
image of 40 x 40 px blocks, which a flow with a mask input reads back exactly; a silhouette fit then
sees blocks: use it for ``learned-flow``), no ground truth. The estimator is
the registry's (``pipeline.loop.registry.ESTIMATORS``, ``make_estimator`` with the view's support,
as the suites do), ``fit(evidence, support_hint="floor" on the floor, num_samples=S, seed=i)``.
The truth's body is rebuilt from the batch's targets (pose, camera_from_body, root, phenotype).

    OMP_NUM_THREADS=1 PYTHONPATH=. .venv/bin/python benchmarks/calibration.py --estimator fit learned \\
        --cases 30 --seed 0 [--num-samples 64] [--json new-file.json]

Prints per estimator the calibration table (root-relative and absolute) and the mode's MPJPE
(ours and the paper's 14 joints), and seconds per fit. Same seed, same numbers. The fit takes
several seconds per view on this CPU (shared with other jobs: timings are upper bounds).
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np


def level_camera(height: float, pitch: float, roll: float) -> np.ndarray:
    """A 4x4 OpenCV ``world_from_camera`` at (0, 0, height) looking along +Y tilted up by ``pitch``
    and rolled by ``roll`` about its optical axis (``pipeline.estimation.flow.camera_attitude``
    gives these three back)."""
    cp, sp = np.cos(pitch), np.sin(pitch)
    z = np.array([0.0, cp, sp])
    x0 = np.array([1.0, 0.0, 0.0])
    y0 = np.cross(z, x0)  # (0, sin p, -cos p): image down
    cr, sr = np.cos(roll), np.sin(roll)
    T = np.eye(4)
    T[:3, 0] = cr * x0 - sr * y0
    T[:3, 1] = sr * x0 + cr * y0
    T[:3, 2] = z
    T[2, 3] = height
    return T


def blocky_mask(cells: np.ndarray, width: int, height: int, grid=(16, 12)) -> np.ndarray:
    """(H, W) bool image of a coarse mask's cells (row-major cols x rows) as blocks."""
    cols, rows = grid
    g = np.asarray(cells, bool).reshape(rows, cols)
    v = np.minimum((np.arange(height) * rows) // height, rows - 1)
    u = np.minimum((np.arange(width) * cols) // width, cols - 1)
    return g[v[:, None], u[None, :]]


def draw_views(num: int, seed: int, model, mask: bool = False, poses: str = "test"):
    """``num`` views (one per body) of the held-out test poses (``poses`` "test"; "train": of the
    training poses, for fitting a calibration constant without touching the test poses): a list of
    dicts with the evidence, the support and the truth (joints (17, 3), vertices (V, 3), world
    frame), drawn from batches of ``seed``, seed + 1, ..."""
    import torch

    from pipeline.body.model import BodyParams
    from pipeline.body.pose_library import held_out_poses, training_poses
    from pipeline.camera import Camera
    from pipeline.estimation.flow import camera_attitude
    from pipeline.estimation.training_data import SUPPORTS, PoseSource, TrainingDataConfig, TrainingDataGenerator
    from pipeline.rotations import matrix_to_axis_angle_stable
    from pipeline.sensing.detections import Detection2D, Evidence

    if poses not in ("test", "train"):
        raise ValueError(f"poses: 'test' or 'train' (got {poses!r})")
    keys = held_out_poses() if poses == "test" else training_poses()
    cfg = TrainingDataConfig(poses=PoseSource(keys=keys), bodies_per_batch=min(32, max(num, 1)),
                             views_per_body=1)
    gen = TrainingDataGenerator(cfg, body_model=model)
    views = []
    k = 0
    while len(views) < num:
        b = gen.generate(seed + k)
        k += 1
        W, H = cfg.image_size
        for i in range(len(b)):
            if len(views) == num:
                break
            T = level_camera(float(b.camera_height[i]), float(b.camera_pitch[i]), float(b.camera_roll[i]))
            h, p, r = camera_attitude(T)
            assert abs(h - b.camera_height[i]) < 1e-5 and abs(p - b.camera_pitch[i]) < 1e-5 and abs(r - b.camera_roll[i]) < 1e-5
            conf = np.asarray(b.confidence[i], dtype=np.float64)
            found = bool((conf > 0).any())
            det = Detection2D("simulated", b.uv_pixels(b.keypoints[i]), conf, found, "ok" if found else "no person found",
                              (W, H))
            sil = blocky_mask(b.mask[i], W, H) if mask and b.mask is not None else None
            ev = Evidence(det, Camera(b.intrinsics, T), silhouette=sil)
            R_wc = torch.as_tensor(T[:3, :3])
            R = R_wc @ torch.as_tensor(b.orient_cam_matrix[i], dtype=torch.float64)
            t = R_wc @ torch.as_tensor(b.root_cam[i], dtype=torch.float64) + torch.as_tensor(T[:3, 3])
            gt = BodyParams(torch.as_tensor(b.pose[i:i + 1]), matrix_to_axis_angle_stable(R[None].float()),
                            t[None].float(), torch.as_tensor(b.phenotype[i:i + 1]))
            with torch.no_grad():
                out = model(gt.to(model.dtype))
            joints = out.joints[0].double().numpy()
            j_batch = np.asarray(b.joints3d_cam[i], np.float64) @ T[:3, :3].T + T[:3, 3]
            if np.abs(joints - j_batch).max() > 2e-3:
                raise RuntimeError(f"view {len(views)}: the rebuilt truth is {np.abs(joints - j_batch).max():.4f} m "
                                   f"off the batch's joints")
            views.append({"evidence": ev, "support": SUPPORTS[int(b.support[i])], "joints": joints,
                          "vertices": out.vertices[0].double().numpy(), "truncation": float(b.truncation[i]),
                          "detected": int(b.detected[i].sum()), "pose_key": b.pose_keys[int(b.pose_key[i])]})
    return views


def run_estimator(name: str, views: list[dict], model, num_samples: int, progress=print) -> dict:
    """Fit every view with the registry's estimator ``name``; the calibration summary and errors."""
    from pipeline.estimation.uncertainty import forward_samples
    from pipeline.evaluation.calibration import calibration_record, summarise_calibration
    from pipeline.evaluation.metrics import mpjpe, mpjpe_paper
    from pipeline.loop.episode import make_estimator

    cache: dict = {}
    recs, mp, mp14, fit_s = [], [], [], []
    for i, v in enumerate(views):
        est = make_estimator(name, model, v["support"], cache)
        t = time.perf_counter()
        dist = est.fit(v["evidence"], support_hint="floor" if v["support"] == "floor" else None,
                       num_samples=num_samples, seed=i)
        fit_s.append(time.perf_counter() - t)
        import torch

        with torch.no_grad():
            mode = model(dist.ml.to(model.dtype))
        s = forward_samples(model, dist.samples)
        mj = mode.joints[0].double().numpy()
        recs.append(calibration_record(s.joints, mj, v["joints"], s.vertices, mode.vertices[0].double().numpy(),
                                       v["vertices"], model.faces))
        mp.append(1000 * mpjpe(mj, v["joints"]))
        mp14.append(1000 * mpjpe_paper(mj, v["joints"]))
        progress(f"  {name} view {i + 1}/{len(views)} ({v['support']}, {v['pose_key']}, {v['detected']} keypoints): "
                 f"MPJPE {mp[-1]:.0f} mm, e²/σ² {recs[-1]['relative']['z2_mean']:.2f}, fit {fit_s[-1]:.1f} s")
    return {"estimator": name, "views": len(views), "num_samples": num_samples,
            "mpjpe_mm": float(np.mean(mp)), "mpjpe_paper_mm": float(np.mean(mp14)),
            "fit_s": {"mean": float(np.mean(fit_s)), "max": float(np.max(fit_s))},
            "calibration": summarise_calibration(recs)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--estimator", nargs="+", default=["fit", "learned"], help="registry names (default: fit learned)")
    ap.add_argument("--cases", type=int, default=30, help="held-out views (one per body)")
    ap.add_argument("--seed", type=int, default=0, help="first batch seed")
    ap.add_argument("--num-samples", type=int, default=64, help="samples S per estimate")
    ap.add_argument("--poses", choices=("test", "train"), default="test",
                    help="the held-out test poses (default) or the training poses (to fit a calibration constant)")
    ap.add_argument("--mask", action="store_true", help="give the views the batches' coarse person masks (as blocks)")
    ap.add_argument("--json", type=pathlib.Path, default=None, help="also write the numbers to this NEW file")
    args = ap.parse_args(argv)
    if args.cases < 3:
        ap.error(f"--cases: need at least 3 views for a rank correlation (got {args.cases})")
    if args.num_samples < 2:
        ap.error(f"--num-samples: must be >= 2 (got {args.num_samples})")
    if args.json is not None and args.json.exists():
        ap.error(f"--json: {args.json} exists; this script writes only a new file")
    import torch

    from pipeline.body.model import BodyModel
    from pipeline.evaluation.calibration import calibration_table_lines
    from pipeline.loop.registry import ESTIMATORS, RegistryError

    for name in args.estimator:
        try:
            ESTIMATORS.check(name)
        except RegistryError as e:
            ap.error(f"--estimator {name}: {e}")
    torch.set_num_threads(1)
    model = BodyModel()
    t0 = time.perf_counter()
    views = draw_views(args.cases, args.seed, model, mask=args.mask, poses=args.poses)
    sup = {s: sum(v["support"] == s for v in views) for s in ("floor", "chair", "bed")}
    print(f"{len(views)} views of the {args.poses} poses (seed {args.seed}) in {time.perf_counter() - t0:.1f} s: {sup}; "
          f"mean truncation {np.mean([v['truncation'] for v in views]):.2f}, "
          f"mean detected keypoints {np.mean([v['detected'] for v in views]):.1f}, "
          f"no person found in {sum(v['detected'] == 0 for v in views)}", flush=True)
    results = []
    for name in args.estimator:
        r = run_estimator(name, views, model, args.num_samples, progress=lambda m: print(m, flush=True))
        results.append(r)
    print()
    for r in results:
        print(f"## estimator {r['estimator']}: {r['views']} views, S = {r['num_samples']}; mode MPJPE "
              f"{r['mpjpe_mm']:.1f} mm (paper's 14 joints {r['mpjpe_paper_mm']:.1f}); fit {r['fit_s']['mean']:.2f} s "
              f"mean, {r['fit_s']['max']:.2f} s max (loaded shared CPU)")
    print("\n".join(calibration_table_lines({r["estimator"]: r["calibration"] for r in results},
                                           f"synthetic views of the {args.poses} poses (benchmarks/calibration.py)")))
    if args.json is not None:
        from pipeline.files import atomic_write_bytes

        cmd = "benchmarks/calibration.py " + " ".join(sys.argv[1:] if argv is None else argv)
        atomic_write_bytes(args.json, (json.dumps({"command": cmd, "results": results}, indent=1) + "\n").encode())
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
