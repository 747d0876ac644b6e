"""Qualitative figures: the ground-truth body (grey) against an estimate (orange), rendered in
Blender (Workbench) from the case's own camera and from a third-person view at 2.2 m."""
from __future__ import annotations

import pathlib

import numpy as np
import torch

from pipeline.body import skeleton
from pipeline.body.model import BodyModel, BodyParams
from pipeline.camera import Camera, Intrinsics, look_at
from pipeline.scene.resolve import ResolvedScene
from pipeline.scene.spec import RenderSpec

GT_COLOR = (0.55, 0.55, 0.58)
EST_COLOR = (0.95, 0.45, 0.10)


def _render(camera: Camera) -> np.ndarray:
    from studio import blender_scene, render

    blender_scene.set_camera(camera)
    return render.render_rgb()


def render_comparison(path, resolved: ResolvedScene, model: BodyModel, estimate: BodyParams, title: str = "",
                      size: tuple[int, int] = (480, 360)) -> pathlib.Path:
    """Write a two-panel PNG: the case's first view and a view from 2.2 m, 45° off the person's
    front, 1.6 m high; floor and furniture kept, walls dropped (they would block the wide view)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.evaluation.report import atomic_savefig
    from studio import blender_scene, render

    blender_scene.reset()
    render.configure(RenderSpec(engine="workbench", samples=1, denoise=False), resolved.spec.seed)
    for i, m in enumerate(resolved.meshes):
        if i == resolved.human_index or m.name.startswith("wall") or m.name in ("ceiling", "blanket"):
            continue
        color = getattr(m, "color", None) or (0.7, 0.7, 0.7)
        blender_scene.add_mesh(f"ctx_{m.name}", m.vertices, m.faces, [blender_scene._material(f"m_{m.name}", color)])
    faces = np.asarray(model.faces)
    blender_scene.add_mesh("gt", resolved.human_vertices, faces, [blender_scene._material("gt", GT_COLOR)], smooth=True)
    with torch.no_grad():
        v_est = model(estimate.to(model.dtype)).vertices[0].double().numpy()
    blender_scene.add_mesh("estimate", v_est, faces, [blender_scene._material("est", EST_COLOR)], smooth=True)

    view = resolved.spec.views[0].name
    cam0 = resolved.cameras[view]
    w, h = size
    intr = Intrinsics.from_hfov(w, h, 1.047)
    cam0 = Camera(intr, cam0.world_from_camera)
    pelvis = resolved.body.joints[0, skeleton.EVAL_JOINT_NAMES.index("Pelvis")].double().numpy()
    yaw = np.radians(resolved.spec.human.yaw_deg)
    front = np.array([np.sin(yaw), -np.cos(yaw), 0.0])  # the person faces -Y at yaw 0
    side = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    eye = pelvis + 2.2 * (0.7071 * front + 0.7071 * side)
    eye[2] = 1.6
    cam1 = Camera(Intrinsics.from_hfov(w, h, 0.9), look_at(eye, pelvis + np.array([0, 0, 0.1])))
    images = [_render(cam0), _render(cam1)]
    fig, axes = plt.subplots(1, 2, figsize=(2 * w / 100, h / 100 + 0.5))
    for ax, img, t in zip(axes, images, ("robot camera", "third-person view")):
        ax.imshow(img)
        ax.set_title(t, fontsize=9)
        ax.axis("off")
    fig.suptitle(f"{title}   grey: ground truth, orange: estimate", fontsize=9)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_savefig(fig, path)
    plt.close(fig)
    return path
