"""The dataset card: ``DIR/README.md`` (how it was made, counts, truncation and occlusion
histograms, example images) with ``DIR/card/contact_sheet.png`` and ``DIR/card/histograms.png``.

Everything here is a function of the sample folders and the config: no timings, worker counts or
dates, so the card of a resumed, sharded or Ray-made dataset is byte-identical to a one-go local run.
"""
from __future__ import annotations

import collections
import io
import pathlib

import cv2
import numpy as np

from studio.generate.config import GenerateConfig

BINS = np.linspace(0.0, 1.0, 11)
SHEET_COLUMNS = 4
SHEET_MAX = 16
THUMB_WIDTH = 320


def histogram(values: np.ndarray) -> np.ndarray:
    """(10,) counts of ``values`` in [0, 0.1), ..., [0.9, 1.0] (1.0 in the last bin)."""
    return np.histogram(np.clip(np.asarray(values, np.float64), 0.0, 1.0), bins=BINS)[0]


def sheet_indices(indices: list[int], k: int = SHEET_MAX) -> list[int]:
    """Up to ``k`` sample indices spread evenly over the sorted ``indices``."""
    if len(indices) <= k:
        return list(indices)
    pick = np.linspace(0, len(indices) - 1, k).round().astype(int)
    return [indices[i] for i in pick]


def _thumb(rgb: np.ndarray, ann: dict, index: int) -> np.ndarray:
    img = np.ascontiguousarray(rgb[:, :, ::-1])  # BGR for OpenCV drawing
    h, w = img.shape[:2]
    s = max(1, round(w / 320))
    x, y, bw, bh = ann["bbox"]
    cv2.rectangle(img, (int(x), int(y)), (int(x + bw) - 1, int(y + bh) - 1), (255, 255, 0), s)
    k = ann["keypoints"]
    for j in range(17):
        u, v, flag = k[3 * j], k[3 * j + 1], k[3 * j + 2]
        if flag:
            color = (0, 220, 0) if flag == 2 else (0, 140, 255)
            cv2.circle(img, (int(round(u)), int(round(v))), 2 * s + 1, color, -1, lineType=cv2.LINE_8)
    scale = THUMB_WIDTH / w
    t = cv2.resize(img, (THUMB_WIDTH, max(1, round(h * scale))), interpolation=cv2.INTER_AREA)
    label = f"#{index} trunc {ann['truncation']:.2f} occ {ann['occlusion']:.2f}"
    cv2.rectangle(t, (0, 0), (THUMB_WIDTH - 1, 15), (0, 0, 0), -1)
    cv2.putText(t, label, (3, 11), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 255), 1, cv2.LINE_8)
    return t


# RGB of instance ids 0 background, 1 human, 2 robot, 3 blanket, 4 furniture (render-free thumbnails)
INSTANCE_COLORS = np.array([[40, 40, 40], [230, 160, 120], [200, 200, 200], [90, 120, 200], [140, 100, 60]], np.uint8)


def contact_sheet(root: pathlib.Path, rows: list[dict]) -> np.ndarray | None:
    """(H, W, 3) BGR grid of example RGB images with their box and keypoints (green visible,
    orange occluded), or None without samples."""
    if not rows:
        return None
    by_index = {r["index"]: r for r in rows}
    thumbs = []
    for i in sheet_indices(sorted(by_index)):
        r = by_index[i]
        path = pathlib.Path(root) / r["imgname"]
        if path.name == "instance.png":  # a render-free dataset: the instance ids in colour
            rgb = INSTANCE_COLORS[np.minimum(cv2.imread(str(path), cv2.IMREAD_UNCHANGED), len(INSTANCE_COLORS) - 1)]
        else:
            rgb = cv2.imread(str(path), cv2.IMREAD_COLOR)[:, :, ::-1]
        thumbs.append(_thumb(rgb, r["annotation"], i))
    th, tw = thumbs[0].shape[:2]
    cols = min(SHEET_COLUMNS, len(thumbs))
    n_rows = -(-len(thumbs) // cols)
    sheet = np.full((n_rows * th + (n_rows - 1) * 4, cols * tw + (cols - 1) * 4, 3), 255, np.uint8)
    for k, t in enumerate(thumbs):
        rr, cc = divmod(k, cols)
        sheet[rr * (th + 4): rr * (th + 4) + t.shape[0], cc * (tw + 4): cc * (tw + 4) + t.shape[1]] = t
    return sheet


def histograms_png(trunc: np.ndarray, occ: np.ndarray) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(8, 3), dpi=100)
    for ax, values, title in ((axes[0], trunc, "truncation (body vertices outside the image)"),
                              (axes[1], occ, "occlusion (amodal person pixels hidden)")):
        ax.bar(BINS[:-1], histogram(values), width=0.1, align="edge", color="#3b6ea5", edgecolor="white")
        ax.set_xlim(0, 1)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("ratio")
        ax.set_ylabel("samples")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def _hist_table(trunc: np.ndarray, occ: np.ndarray) -> list[str]:
    ht, ho = histogram(trunc), histogram(occ)
    lines = ["| ratio | truncation | occlusion |", "| --- | ---: | ---: |"]
    for k in range(10):
        hi = "1.0]" if k == 9 else f"{BINS[k + 1]:.1f})"
        lines.append(f"| [{BINS[k]:.1f}, {hi} | {ht[k]} | {ho[k]} |")
    return lines


def card_text(cfg: GenerateConfig, seed: int, num: int, rows: list[dict], failed: list[dict], missing: int,
              config_yaml: str) -> str:
    """The README.md of the dataset."""
    n = len(rows)
    trunc = np.array([r["annotation"]["truncation"] for r in rows], np.float64)
    occ = np.array([r["annotation"]["occlusion"] for r in rows], np.float64)
    presets = collections.Counter(r["annotation"]["preset"] for r in rows)
    occl = collections.Counter(k for r in rows for k, v in r["annotation"]["occluders"].items() if v)
    vis = np.array([r["annotation"]["keypoints"][2::3] for r in rows], dtype=np.int64).reshape(-1, 17)
    w, h = cfg.camera.image_size
    L = [
        f"# {cfg.name}",
        "",
        "A close-range human mesh recovery dataset made by `hmr-studio generate` (hmr-studio, Blender "
        "`bpy` 5.0.1, the Anny body model): a Toyota HSR robot's head camera looks at a posed person "
        f"from {cfg.camera.distance_m[0]:g}-{cfg.camera.distance_m[1]:g} m, so the person is truncated and "
        "occluded (blanket, furniture, the robot's own arm); every label is exact ground truth from "
        "ray casting the rendered triangles.",
        "",
        "## How it was made",
        "",
        f"- Dataset seed **{seed}**, samples requested **{num}** (indices 0-{num - 1}); sample *i* is a function of "
        "(config, seed, *i*) alone: the same files whatever the engine, worker count or shard.",
        f"- Scenes (preset: weight): {', '.join(f'{k}: {v:g}' for k, v in cfg.scenes.items())}; poses: "
        f"{cfg.poses.source} (noise x{cfg.poses.noise_scale:g}); subjects: {cfg.subjects.phenotype} "
        f"({cfg.subjects.height_range_m[0]:g}-{cfg.subjects.height_range_m[1]:g} m, "
        f"{cfg.subjects.mass_range_kg[0]:g}-{cfg.subjects.mass_range_kg[1]:g} kg), clothing {cfg.subjects.clothing}.",
        f"- Camera: HSR head camera {w} x {h} px, hfov {cfg.camera.hfov_rad:g} rad, azimuth "
        f"{cfg.camera.azimuth_deg[0]:g}..{cfg.camera.azimuth_deg[1]:g} deg, height {cfg.camera.height_m[0]:g}-"
        f"{cfg.camera.height_m[1]:g} m, looking at {', '.join(cfg.camera.look_at)} (+-{cfg.camera.look_at_jitter_m:g} m).",
        f"- Occluders: blanket p = {cfg.occluders.blanket.probability:g} on {', '.join(cfg.occluders.blanket.supports)} "
        f"(cloth {cfg.occluders.blanket.resolution}^2, {cfg.occluders.blanket.frames} frames), side table p = "
        f"{cfg.occluders.furniture.probability:g}, robot arm raised p = {cfg.occluders.arm.probability:g}.",
        f"- Renderer: {cfg.sensors.render.engine}" + (f", {cfg.sensors.render.samples} samples, denoise "
                                                       f"{cfg.sensors.render.denoise}" if cfg.sensors.render.engine == "cycles" else "")
        + f"; LiDAR {cfg.sensors.lidar.num_beams} beams; {cfg.sensors.touch_contacts} touch contacts per sample.",
        "- The full config is `generate.yaml` (and below).",
        "",
        "## Counts",
        "",
        "| | samples |",
        "| --- | ---: |",
        f"| complete | {n} |",
        f"| failed (failures.json) | {len(failed)} |",
        f"| not made yet | {missing} |",
    ]
    L += [f"| preset {k} | {presets[k]} |" for k in sorted(presets)]
    names = {"blanket": "blanket", "side_table": "side table", "robot_arm_raised": "robot arm raised",
             "furniture_support": "on a chair or bed"}
    L += [f"| occluder: {names.get(k, k)} | {occl[k]} |" for k in sorted(occl)]
    if n:
        L += [f"| keypoints visible (v=2) / occluded (v=1) / outside (v=0) | {int((vis == 2).sum())} / "
              f"{int((vis == 1).sum())} / {int((vis == 0).sum())} |",
              f"| mean truncation / occlusion | {trunc.mean():.3f} / {occ.mean():.3f} |"]
    L += ["", "## Truncation and occlusion", "",
          "Truncation: fraction of the body's vertices outside the image. Occlusion: fraction of the "
          "person's amodal pixels (the person alone) hidden by other objects.", ""]
    L += _hist_table(trunc, occ)
    L += ["", "![histograms](card/histograms.png)", "", "## Examples", "",
          "Evenly spaced samples; box = visible mask, dots = COCO keypoints (green visible, orange occluded).", "",
          "![contact sheet](card/contact_sheet.png)", "",
          "## Files", "",
          "- `annotations/person_keypoints.json`: COCO keypoints (17 keypoints, v = 0 outside the image / "
          "1 occluded / 2 visible, RLE masks of the visible person, boxes, areas); load with "
          "`pycocotools.coco.COCO(path)`; image `file_name`s are relative to this folder.",
          "- `labels.npz`: BEDLAM/AGORA-style arrays (image names, pose and shape, translation, camera "
          "intrinsics `cam_int` and extrinsics `cam_ext`, 2D and 3D joints and keypoints, flags, ratios).",
          "- `samples/<index>/`: rgb.png, depth.npy (float32 m along the optical axis, 0 = no hit), "
          "instance.png (0 background, 1 human, 2 robot, 3 blanket, 4 furniture), parts.png (0, 1..16 body "
          "parts), vertex_visibility.npy, lidar.npz, gt.npz, labels.json, coco.json (+ touch.json).",
          "- `failures.json`: the samples that failed every attempt, with the reasons.",
          "- Frames and units: hmr-studio's docs/conventions.md; the format: docs/generate.md.",
          "", "## Config", "", "```yaml", config_yaml.rstrip(), "```", ""]
    return "\n".join(L)
