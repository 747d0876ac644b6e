"""Timings of the active measurement (pipeline.loop.active_measurement) on the standing scene.

1. scoring all 24 candidate views (eq. 6: z-buffer visibility + the sigma sum) given sigma and the
   ML mesh, mean +- std over repeats (the paper: 6.4 +- 2.0 ms), at 1/4 and 1/8 resolution, and the
   exact Embree test (pipeline.visibility.ground_truth.vertex_visibility) of the same views for reference,
   and the keypoints' view score (their flags on the z-buffer and the information of their image
   positions on S = 64 samples: ``LoopConfig.view_points = "keypoints"``);
2. sigma_mesh from S samples (forward of S bodies + the positional variance) for S = 16, 64, 256;
3. the touch choice (eq. 8-9) with the real batched touch IK from the 'front' view's robot state
   (arm only, approach cone 0.6 rad), over all vertices and over the 2 cm down-sampled set.

    .venv/bin/python benchmarks/active_measurement.py [--repeats 20] [--no-touch]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from pipeline.body.surface import vertex_normals
from pipeline.loop import active_measurement as am
from pipeline.body import skeleton
from pipeline.body.model import BodyModel, BodyParams
from pipeline.loop import information as info
from pipeline.visibility.ground_truth import JOINT_OCCLUSION_MARGIN_M, nearest_vertex_distance, vertex_visibility
from pipeline.visibility.zbuffer import point_visibility_from_raster, rasterize, vertex_visibility_from_raster
from pipeline.visibility.raycast import RayCaster
from pipeline.scene.resolve import resolve_scene
from pipeline.scene.robot_views import attach_robot, obstacles_for
from pipeline.scene.spec import load_scene
from pipeline.estimation.uncertainty import forward_samples, positional_variance


def perturbed(params: BodyParams, S: int, seed: int = 0, pose_std_rad: float = 0.15) -> BodyParams:
    """S copies of ``params`` with Gaussian pose noise (a stand-in for p(theta, beta | I))."""
    g = torch.Generator().manual_seed(seed)
    pose = params.pose.repeat(S, 1, 1) + pose_std_rad * torch.randn((S,) + tuple(params.pose.shape[1:]), generator=g)
    rep = lambda t: t.repeat(S, *([1] * (t.dim() - 1)))  # noqa: E731
    return BodyParams(pose, rep(params.global_orient), rep(params.transl), rep(params.phenotype))


def ms(ts) -> str:
    a = np.asarray(ts) * 1e3
    return f"{a.mean():.1f} ± {a.std():.1f}"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--no-touch", action="store_true")
    args = ap.parse_args(argv)
    model = BodyModel()
    resolved = resolve_scene(load_scene("standing"), model)
    V = np.asarray(resolved.human_vertices, dtype=np.float64)
    F = np.asarray(resolved.meshes[resolved.human_index].faces)
    root = np.asarray(resolved.placement.translation)
    cams = am.candidate_cameras(am.candidate_views(root[:2], look_at=root))
    rows = []

    # sigma_mesh from S samples
    sig, outs = {}, {}
    for S in (16, 64, 256):
        p = perturbed(resolved.params, S)
        ts = []
        for _ in range(3 if S < 256 else 2):
            t = time.perf_counter()
            out = forward_samples(model, p)
            sig[S] = positional_variance(out.vertices)
            outs[S] = out
            ts.append(time.perf_counter() - t)
        rows.append((f"sigma_mesh from S = {S} samples (forward + variance)", ms(ts), len(ts)))
        print(rows[-1], flush=True)
    sigma = sig[64]

    # view scoring
    for scale in (4, 8):
        ts = []
        for _ in range(args.repeats):
            c = am.choose_view(V, F, sigma, cams, scale=scale)
            ts.append(c.elapsed_s)
        rows.append((f"score + choose 24 views, z-buffer 1/{scale}", ms(ts), args.repeats))
        print(rows[-1], "best", c.index, flush=True)
    # the keypoints' view score (LoopConfig.view_points = "keypoints"): the raster, the keypoints'
    # flags on it, and the information of their image positions on S = 64 samples
    kp = resolved.body.keypoints[0].double().numpy()
    under = nearest_vertex_distance(kp, V)
    state = info.joint_state(outs[64].joints.double().numpy())
    kps = outs[64].keypoints.double().numpy()
    ts, tf = [], []
    for _ in range(args.repeats):
        t = time.perf_counter()
        r = rasterize(V, F, cams)
        vertex_visibility_from_raster(r)
        t1 = time.perf_counter()
        _, kvis, _ = point_visibility_from_raster(r, cams, kp, under, JOINT_OCCLUSION_MARGIN_M)
        for k, cam in enumerate(cams):
            uv, _ = cam.project(kps[:, kvis[k]].reshape(-1, 3))
            info.view_gain(state, uv.reshape(len(kps), -1), 10.0)
        tf.append(time.perf_counter() - t1)
        ts.append(time.perf_counter() - t)
    rows.append(("24 views' keypoint flags + keypoint information (S = 64), given the raster", ms(tf), args.repeats))
    rows.append(("the same with the raster and the vertices' visibility", ms(ts), args.repeats))
    print(rows[-2], rows[-1], flush=True)
    caster = RayCaster([(V, F)])
    ts = []
    for _ in range(max(3, args.repeats // 4)):
        t = time.perf_counter()
        vis = np.stack([vertex_visibility(cam, caster, V) for cam in cams])
        (vis.astype(float) @ sigma).argmax()
        ts.append(time.perf_counter() - t)
    rows.append(("score 24 views, exact Embree rays (reference)", ms(ts), len(ts)))
    print(rows[-1], flush=True)

    if not args.no_touch:
        resolved = attach_robot(resolved)
        start = resolved.robot_states["front"]
        fn = am.touch_reachable_fn(resolved.robot, start, obstacles_for(resolved))
        normals = vertex_normals(V, F)
        names = {i: n for n, i in skeleton.BODY_PART_IDS.items()}
        for label, cand in (("all vertices", None), ("2 cm down-sampled", am.touch_candidates(V, 0.02))):
            ch = am.choose_touch_target(sigma, V, normals, fn, candidates=cand)
            part = names.get(int(model.vertex_parts[ch.vertex]), "?") if ch.success else "-"
            rows.append((f"touch choice, {label}: vertex {ch.vertex} ({part}), {ch.evaluated} IK targets",
                         f"{ch.elapsed_s * 1e3:.0f}", 1))
            print(rows[-1], ch.reason, flush=True)

    print()
    print("| step | time [ms] | runs |")
    print("|---|---|---|")
    for name, t, n in rows:
        print(f"| {name} | {t} | {n} |")


if __name__ == "__main__":
    main()
