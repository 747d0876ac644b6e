"""Exact ground-truth passes and visibility flags, by ray casting the full scene (numpy).

Ids: ``INSTANCE_IDS`` below is the legend of ``instance.png``; ``parts.png`` holds
``skeleton.BODY_PART_IDS`` (0 where the pixel is not the human).
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from pipeline.camera import Camera
from pipeline.visibility.raycast import RayCaster

INSTANCE_IDS: dict[str, int] = {"background": 0, "human": 1, "robot": 2, "blanket": 3, "furniture": 4}

# A vertex is visible when the first surface on the ray to it lies no more than this far in
# front of it [m]. Triangles sharing the vertex are hit at the vertex itself (up to float32
# round-off, ~1e-6 m at 1 m), so any larger gap is a genuine occluder.
VERTEX_VISIBILITY_TOLERANCE_M = 1e-3
# A joint lies inside the body; the ray to it first crosses the skin in front of it. It counts as
# occluded when that first surface is not the human, or lies further in front of the joint than
# the joint's depth under the skin plus this margin [m].
JOINT_OCCLUSION_MARGIN_M = 0.03


@dataclasses.dataclass
class GroundTruthImages:
    """Per-pixel passes of one view, (H, W) each.

    depth:    float32 metres along the optical axis, 0 where nothing is hit
    instance: uint8 ``INSTANCE_IDS``
    parts:    uint8 body-part ids (0 = not the human)
    """

    depth: np.ndarray
    instance: np.ndarray
    parts: np.ndarray


def render_passes(
    camera: Camera, caster: RayCaster, mesh_instance_ids: list[int], human_mesh: int, face_parts: np.ndarray
) -> GroundTruthImages:
    """One ray through each pixel centre of ``camera`` against the scene in ``caster``.

    mesh_instance_ids: instance id of each mesh of the caster; human_mesh: index of the human mesh;
    face_parts: (F,) body-part id of each human triangle.
    """
    w, h = camera.intrinsics.width, camera.intrinsics.height
    origin, dirs = camera.pixel_rays()
    cast_image = getattr(caster, "cast_image", None)  # a caster that knows a cheaper way to cast an image
    hits = cast_image(camera, origin, dirs) if cast_image is not None else caster.cast(origin, dirs)
    depth = np.where(hits.hit, hits.t, 0.0).astype(np.float32)  # directions have camera z = 1
    ids = np.asarray(mesh_instance_ids + [INSTANCE_IDS["background"]], dtype=np.uint8)
    instance = ids[hits.mesh]  # mesh -1 indexes the appended background id
    parts = np.zeros(hits.mesh.shape, dtype=np.uint8)
    is_human = hits.mesh == human_mesh
    parts[is_human] = face_parts[hits.triangle[is_human]]
    return GroundTruthImages(depth.reshape(h, w), instance.reshape(h, w), parts.reshape(h, w))


def _rays_to(camera: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    origin = camera.position
    return origin, np.asarray(points, dtype=np.float64) - origin  # t = 1 at the point


def vertex_visibility(
    camera: Camera, caster: RayCaster, vertices: np.ndarray, tolerance_m: float = VERTEX_VISIBILITY_TOLERANCE_M
) -> np.ndarray:
    """(V,) bool: the vertex projects inside the image and nothing in the scene hides it."""
    uv, z = camera.project(vertices)
    origin, d = _rays_to(camera, vertices)
    hits = caster.cast(origin, d)
    dist = np.linalg.norm(d, axis=1)
    gap = (1.0 - hits.t) * dist  # how far in front of the vertex the first hit lies [m]
    unoccluded = gap <= tolerance_m
    return camera.in_frame(uv, z) & unoccluded


@dataclasses.dataclass
class PointFlags:
    """Projection and visibility of N points (joints or keypoints) in one view.

    uv (N, 2) pixels, depth (N,) metres along the optical axis, in_frame / occluded / visible (N,) bool.
    ``occluded`` is evaluated for every point, inside the frame or not; ``visible = in_frame & ~occluded``.
    """

    uv: np.ndarray
    depth: np.ndarray
    in_frame: np.ndarray
    occluded: np.ndarray
    visible: np.ndarray


_TREES: list = []  # [(vertices array, its k-d tree)], the last two vertex arrays


def nearest_vertex_distance(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """(N,) distance [m] from each of ``points`` (N, 3) to its nearest row of ``vertices`` (V, 3).

    Exactly ``sqrt(min_v ((p - v) ** 2).sum(-1))`` of the brute-force table, by the same arithmetic
    over only the vertices a k-d tree puts within (its nearest distance + 1e-6 relative + 1 nm):
    the brute-force minimum is among them, and each candidate's value is computed as in the table.
    The tree of a vertex array is kept while the array is (the views of one scene share it)."""
    points = np.asarray(points, dtype=np.float64)
    vertices = np.asarray(vertices, dtype=np.float64)
    if len(points) == 0 or len(vertices) == 0:
        d2 = ((points[:, None, :] - vertices[None, :, :]) ** 2).sum(-1)
        return np.sqrt(d2.min(1)) if len(vertices) else np.full(len(points), np.inf)
    tree = next((t for v, t in _TREES if v is vertices), None)
    if tree is None:
        tree = cKDTree(vertices)
        _TREES.insert(0, (vertices, tree))
        del _TREES[2:]
    dk, _ = tree.query(points)
    out = np.empty(len(points))
    for i, cand in enumerate(tree.query_ball_point(points, dk * (1.0 + 1e-6) + 1e-9)):
        out[i] = np.sqrt((((points[i] - vertices[cand]) ** 2).sum(-1)).min())
    return out


def point_flags(
    camera: Camera,
    caster: RayCaster,
    points: np.ndarray,
    human_mesh: int,
    body_vertices: np.ndarray,
    margin_m: float = JOINT_OCCLUSION_MARGIN_M,
) -> PointFlags:
    """Flags of points on or inside the human body (see JOINT_OCCLUSION_MARGIN_M)."""
    points = np.asarray(points, dtype=np.float64)
    uv, z = camera.project(points)
    in_frame = camera.in_frame(uv, z)
    # depth of each point under the skin: distance to the nearest body vertex
    under_skin = nearest_vertex_distance(points, body_vertices)
    origin, d = _rays_to(camera, points)
    hits = caster.cast(origin, d)
    dist = np.linalg.norm(d, axis=1)
    gap = np.where(hits.hit, (1.0 - hits.t) * dist, -np.inf)
    blocked_by_other = hits.hit & (hits.mesh != human_mesh) & (hits.t < 1.0)
    too_deep = gap > under_skin + margin_m
    occluded = blocked_by_other | too_deep
    return PointFlags(uv=uv, depth=z, in_frame=in_frame, occluded=occluded, visible=in_frame & ~occluded)
