"""Figures and the markdown report of a closed-loop episode (matplotlib, headless Agg; no Blender).

Every figure is written atomically (temp name, then rename). ``write_report`` lays out the stage
table (absolute per-joint errors like the paper's robot tables, MPJPE, PA-MPJPE) and the figures.
"""
from __future__ import annotations

import io
import json
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pipeline.body import skeleton  # noqa: E402
from pipeline.evaluation.episodes import stage_metrics  # noqa: E402
from pipeline.evaluation.metrics import TABLE_JOINTS  # noqa: E402
from pipeline.files import atomic_write_bytes, atomic_write_text  # noqa: E402

BONES = [
    ("Pelvis", "L Hip"), ("Pelvis", "R Hip"), ("L Hip", "L Knee"), ("R Hip", "R Knee"),
    ("L Knee", "L Ankle"), ("R Knee", "R Ankle"), ("Pelvis", "Spine"), ("Spine", "Thorax"),
    ("Thorax", "Neck"), ("Neck", "Head"), ("Thorax", "L Shoulder"), ("Thorax", "R Shoulder"),
    ("L Shoulder", "L Elbow"), ("R Shoulder", "R Elbow"), ("L Elbow", "L Wrist"), ("R Elbow", "R Wrist"),
]
_IDX = {n: i for i, n in enumerate(skeleton.EVAL_JOINT_NAMES)}


def atomic_savefig(fig, path: pathlib.Path, dpi: int = 110) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, buf.getvalue())


def _draw_skeleton_2d(ax, uv: np.ndarray, color: str, label: str, valid=None) -> None:
    for a, b in BONES:
        i, j = _IDX[a], _IDX[b]
        if valid is not None and not (valid[i] and valid[j]):
            continue
        ax.plot([uv[i, 0], uv[j, 0]], [uv[i, 1], uv[j, 1]], "-", color=color, lw=2)
    ax.plot([], [], "-", color=color, lw=2, label=label)


def view_overlay(path, panels: list[dict]) -> None:
    """Images with the ground-truth (green) and estimated (magenta) skeletons projected.

    panels: dicts with "title", "rgb" (H, W, 3) uint8, "camera" (pipeline Camera),
    "gt_joints" (17, 3), "est_joints" (17, 3), optional "keypoints_uv" (17, 2) + "keypoint_conf" (17,)."""
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.2))
    axes = np.atleast_1d(axes)
    for ax, p in zip(axes, panels):
        ax.imshow(p["rgb"])
        cam = p["camera"]
        h, w = p["rgb"].shape[:2]
        for key, color, label in (("gt_joints", "lime", "ground truth"), ("est_joints", "magenta", "estimate")):
            uv, z = cam.project(np.asarray(p[key]))
            _draw_skeleton_2d(ax, uv, color, label, valid=z > 0.05)
        if p.get("keypoints_uv") is not None:
            conf = np.asarray(p["keypoint_conf"])
            kp = np.asarray(p["keypoints_uv"])[conf > 0]
            ax.scatter(kp[:, 0], kp[:, 1], s=18, c="yellow", edgecolors="k", linewidths=0.5, label="2D detections", zorder=5)
        ax.set_xlim(-0.15 * w, 1.15 * w)
        ax.set_ylim(1.15 * h, -0.15 * h)
        ax.add_patch(plt.Rectangle((0, 0), w, h, fill=False, ec="white", lw=1, ls="--"))
        ax.set_title(p["title"], fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0].legend(loc="lower left", fontsize=7, framealpha=0.7)
    atomic_savefig(fig, pathlib.Path(path))


def sigma_heatmap(path, vertices_list: list[np.ndarray], sigma_list: list[np.ndarray], titles: list[str]) -> None:
    """σ_mesh (per-vertex positional variance, shown as its square root in cm) on the ML mesh,
    from the front (x–z) and the side (y–z), one row per stage."""
    n = len(vertices_list)
    fig, axes = plt.subplots(n, 2, figsize=(7.5, 4.6 * n), squeeze=False)
    vmax = max(float(np.sqrt(s).max()) for s in sigma_list) * 100
    for r, (v, s, t) in enumerate(zip(vertices_list, sigma_list, titles)):
        c = np.sqrt(np.maximum(s, 0)) * 100
        for k, (ax, (a, b), name) in enumerate(zip(axes[r], [(0, 2), (1, 2)], ["front (x–z)", "side (y–z)"])):
            order = np.argsort(v[:, 1] if k == 0 else -v[:, 0])  # paint far points first
            # no marker edges (Agg strokes every edge: half the drawing time); s = 5 pt^2 is the
            # visible size the edged s = 1.5 markers had (1.2 pt disc + 1 pt edge)
            sc = ax.scatter(v[order, a], v[order, b], c=c[order], s=5.0, linewidths=0, cmap="inferno",
                            vmin=0, vmax=vmax)
            ax.set_aspect("equal")
            ax.set_title(f"{t}: {name}", fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
        fig.colorbar(sc, ax=axes[r].tolist(), shrink=0.8, label="sqrt(σ_mesh) [cm]")
    atomic_savefig(fig, pathlib.Path(path))


def view_scores(path, names: list[str], scores: np.ndarray, reachable: np.ndarray, chosen: int, start: str | None = None) -> None:
    """The candidate views' weighted coverage Σσ·f_visible (eq. 6), unreachable ones hatched."""
    fig, ax = plt.subplots(figsize=(max(6, 0.38 * len(names)), 3.6))
    colors = ["tab:orange" if i == chosen else ("tab:blue" if reachable[i] else "lightgrey") for i in range(len(names))]
    bars = ax.bar(range(len(names)), scores, color=colors)
    for i, b in enumerate(bars):
        if not reachable[i]:
            b.set_hatch("//")
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels(names, rotation=70, fontsize=7)
    ax.set_ylabel("Σ σ_i · f_visible_i [m²]")
    ax.set_title(f"camera viewpoint scores (orange: chosen; grey: not reachable){'; start ' + start if start else ''}", fontsize=9)
    atomic_savefig(fig, pathlib.Path(path))


def lidar_top_view(path, scan, legs, body_vertices: np.ndarray | None = None, est_vertices: np.ndarray | None = None) -> None:
    """The scan from above (world x–y): returns, clusters, accepted legs; the body's cross-section."""
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    pts = scan.points_world
    ok = scan.valid
    z = float(scan.world_from_sensor[2, 3])
    if body_vertices is not None:
        band = body_vertices[np.abs(body_vertices[:, 2] - z) < 0.01]
        ax.scatter(band[:, 0], band[:, 1], s=2, c="lime", label="true body at the scan height")
    if est_vertices is not None:
        band = est_vertices[np.abs(est_vertices[:, 2] - z) < 0.01]
        ax.scatter(band[:, 0], band[:, 1], s=2, c="magenta", label="estimate at the scan height")
    ax.scatter(pts[ok, 0], pts[ok, 1], s=3, c="0.4", label="LiDAR returns")
    for c in legs.clusters:
        p = pts[c.indices]
        ax.scatter(p[:, 0], p[:, 1], s=6, c="tab:red" if c.accepted else "tab:blue")
        ax.annotate(f"{c.confidence:.2f}", c.center_world[:2], fontsize=6)
    ax.scatter([], [], s=6, c="tab:red", label="accepted leg clusters")
    ax.scatter([], [], s=6, c="tab:blue", label="rejected clusters")
    s = scan.world_from_sensor[:3, 3]
    ax.plot(s[0], s[1], "k^", ms=8, label="sensor")
    centre = body_vertices.mean(0)[:2] if body_vertices is not None else s[:2]
    ax.set_xlim(centre[0] - 1.2, centre[0] + 1.2)
    ax.set_ylim(centre[1] - 1.2, centre[1] + 1.2)
    ax.set_aspect("equal")
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title(f"2D LiDAR at z = {z:.3f} m (confidence per cluster)", fontsize=9)
    atomic_savefig(fig, pathlib.Path(path))


def skeletons_3d(path, gt: np.ndarray, stages: list[tuple[str, np.ndarray]], points: np.ndarray | None = None,
                 body_vertices: np.ndarray | None = None) -> None:
    """Ground truth against the estimates of several stages, front (x–z) and side (y–z), with the
    measured surface points."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 6))
    colors = ["tab:blue", "tab:orange", "tab:purple", "magenta", "tab:red"]
    for ax, (a, b), name in zip(axes, [(0, 2), (1, 2)], ["front (x–z)", "side (y–z)"]):
        if body_vertices is not None:
            ax.scatter(body_vertices[::7, a], body_vertices[::7, b], s=0.3, c="0.8")
        for (i, j) in [(_IDX[p], _IDX[q]) for p, q in BONES]:
            ax.plot([gt[i, a], gt[j, a]], [gt[i, b], gt[j, b]], "-", color="lime", lw=3)
        for k, (label, J) in enumerate(stages):
            for (i, j) in [(_IDX[p], _IDX[q]) for p, q in BONES]:
                ax.plot([J[i, a], J[j, a]], [J[i, b], J[j, b]], "-", color=colors[k % len(colors)], lw=1.4)
            ax.plot([], [], "-", color=colors[k % len(colors)], label=label)
        ax.plot([], [], "-", color="lime", lw=3, label="ground truth")
        if points is not None and len(points):
            ax.scatter(points[:, a], points[:, b], s=30, marker="x", c="k", label="measured points", zorder=6)
        ax.set_aspect("equal")
        ax.set_title(name, fontsize=9)
    axes[0].legend(fontsize=7, loc="lower left")
    atomic_savefig(fig, pathlib.Path(path))


def stage_errors(path, stage_records: list[dict]) -> None:
    """Absolute per-joint error by stage (the paper's table columns)."""
    cols = list(TABLE_JOINTS) + ["All"]
    fig, ax = plt.subplots(figsize=(8, 3.6))
    n = len(stage_records)
    w = 0.8 / n
    for k, rec in enumerate(stage_records):
        vals = [rec["errors_mm"][c] for c in cols]
        ax.bar(np.arange(len(cols)) + (k - (n - 1) / 2) * w, vals, w, label=rec["name"])
    ax.set_xticks(range(len(cols)))
    ax.set_xticklabels(cols)
    ax.set_ylabel("absolute error [mm]")
    ax.legend(fontsize=7)
    atomic_savefig(fig, pathlib.Path(path))


def stage_table_md(stage_records: list[dict]) -> str:
    """The stage table: ours (17 joints) and, marked (14), the paper's metric on the 14 LSP joints;
    then the root-relative calibration of each stage's samples (e²/σ², 50/80/95 % coverage)."""
    cols = list(TABLE_JOINTS) + ["All"]

    def f(x, d=0):
        return "—" if x is None else f"{x:.{d}f}"

    lines = ["| stage | " + " | ".join(cols) + " | MPJPE | PA-MPJPE | All (14) | MPJPE (14) | PA-MPJPE (14) | "
             "e²/σ² | coverage 50/80/95 % |", "|---" * (len(cols) + 8) + "|"]
    for r in stage_records:
        vals = " | ".join(f"{r['errors_mm'][c]:.0f}" for c in cols)
        c = (r.get("calibration") or {}).get("relative")
        cal = "— | —" if not c else (f"{f(c['z2_mean'], 2)} | " + "/".join(f(c["coverage"].get(p), 2)
                                                                           for p in ("0.5", "0.8", "0.95")))
        lines.append(f"| {r['name']} | {vals} | {r['mpjpe_mm']:.0f} | {r['pa_mpjpe_mm']:.0f} | "
                     f"{f(r.get('all_paper_mm'))} | {f(r.get('mpjpe_paper_mm'))} | {f(r.get('pa_mpjpe_paper_mm'))} | {cal} |")
    return "\n".join(lines)


def write_json(path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=1, sort_keys=False, allow_nan=False))


def write_episode_report(out, episode, gt_joints: np.ndarray, gt_vertices: np.ndarray, meta: dict, wall_s: float) -> dict:
    """``metrics.json``, ``report.md`` and the figures of one closed-loop episode under ``out``."""
    out = pathlib.Path(out)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    metrics = stage_metrics(episode, gt_joints)
    t = episode.timings
    metrics["timings_ms"] = {
        k: {"mean": float(np.mean(v)), "std": float(np.std(v)), "n": len(v)} for k, v in t.items() if len(v)
    }
    metrics["wall_time_s"] = float(wall_s)
    metrics["meta"] = meta
    metrics["contacts"] = [
        {"vertex": c["vertex"], "target": c["target"], "on_map": bool(c.get("on_map", False)), **c["contact"].to_dict()}
        for c in episode.contacts
    ]
    if episode.view_candidates:
        metrics["views"] = [
            {"name": c.name, "azimuth_deg": c.azimuth_deg, "height_m": c.height_m, "score": float(s), "reachable": bool(r)}
            for c, s, r in zip(episode.view_candidates, episode.view_scores, episode.view_reachable)
        ]
        metrics["view_chosen"] = None if episode.view_chosen is None else episode.view_candidates[episode.view_chosen].name
    write_json(out / "metrics.json", metrics)

    panels = []
    for key, stage in (("initial", "initial"), ("camera", "camera")):
        if key in episode.observations:
            obs, det = episode.observations[key], episode.detections[key]
            panels.append({"title": f"{key} view ({det.detector}: {int((det.confidence > 0).sum())} keypoints)",
                           "rgb": obs.rgb, "camera": obs.camera, "gt_joints": gt_joints,
                           "est_joints": episode.stage(stage).joints,
                           "keypoints_uv": det.keypoints_uv, "keypoint_conf": det.confidence})
    figs = []
    if panels:
        view_overlay(fig_dir / "views.png", panels)
        figs.append(("The initial and the chosen view, ground truth (green) and estimate (magenta) projected", "views.png"))
    shown = [s for s in episode.stages if s.name in ("initial", "camera", "final")]
    sigma_heatmap(fig_dir / "sigma.png", [s.vertices for s in shown], [s.sigma for s in shown], [s.name for s in shown])
    figs.append(("σ_mesh on the ML mesh by stage", "sigma.png"))
    if episode.view_candidates:
        view_scores(fig_dir / "view_scores.png", [c.name for c in episode.view_candidates], episode.view_scores,
                    episode.view_reachable, -1 if episode.view_chosen is None else episode.view_chosen)
        figs.append(("The 24 candidate viewpoints' scores (eq. 6)", "view_scores.png"))
    if episode.scan is not None:
        lidar_top_view(fig_dir / "lidar.png", episode.scan, episode.legs, gt_vertices, episode.stages[-1].vertices)
        figs.append(("The LiDAR scan from above with the detected legs", "lidar.png"))
    skeletons_3d(fig_dir / "skeletons.png", gt_joints,
                 [(s.name, s.joints) for s in episode.stages if s.name in ("initial", "camera", "touch", "final")],
                 episode.measurements.points, gt_vertices)
    figs.append(("Ground truth against the estimates, with the touch and LiDAR points", "skeletons.png"))
    stage_errors(fig_dir / "errors.png", metrics["stages"])
    figs.append(("Absolute joint errors by stage", "errors.png"))

    lines = [f"# Closed-loop demo: {meta.get('scene')} (detector: {meta.get('detector')}, start {meta.get('start')})", "",
             f"Command: `{meta.get('command', '')}`  ", f"Wall time: {wall_s:.0f} s", "",
             "Absolute world-frame joint errors in mm (no alignment, as in the paper's robot tables), "
             "root-aligned MPJPE and PA-MPJPE; (14): the paper's metric on the 14 LSP joints (pelvis excluded); "
             "e²/σ² and coverage: the calibration of the stage's samples, pelvis-relative joints "
             "(pipeline/evaluation/calibration.py; nominal 1 and 0.5/0.8/0.95):", "", stage_table_md(metrics["stages"]), ""]
    if episode.view_candidates and episode.view_chosen is not None:
        lines.append(f"Chosen viewpoint: **{metrics['view_chosen']}** "
                     f"({int(np.sum(episode.view_reachable))}/{len(episode.view_candidates)} candidates reachable).")
    n_ok = sum(c["contact"].success and not c.get("on_map", False) for c in episode.contacts)
    lines.append(f"Touches: {n_ok}/{len(episode.contacts)} contacts. "
                 f"LiDAR leg points: {0 if episode.legs is None else int(episode.legs.leg_mask.sum())}.")
    lines.append("")
    lines.append("Timings (mean ± std ms): " + ", ".join(
        f"{k} {v['mean']:.1f} ± {v['std']:.1f} (n={v['n']})" for k, v in metrics["timings_ms"].items()))
    lines.append("")
    for caption, f in figs:
        lines += [f"## {caption}", "", f"![{caption}](figures/{f})", ""]
    atomic_write_text(out / "report.md", "\n".join(lines))
    return metrics
