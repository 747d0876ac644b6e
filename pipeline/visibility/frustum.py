"""Which pixels of a camera can see a set of triangles at all (numpy): a conservative mask, so that a
ray caster need only cast the rays through those pixels and the result stays exact.

A ray through a pixel centre (:meth:`pipeline.camera.Camera.pixel_rays`: camera-frame direction
``((u - cx) / fx, (v - cy) / fy, 1)``, ``t > 0``) can meet a triangle only at a point with camera
depth ``z > 0`` whose projection is that pixel centre. So, per triangle:

* all corners behind the camera plane (``z < -BEHIND_M``): no ray meets it;
* all corners at ``z >= NEAR_M``: it is met only inside the box of its projected corners (the
  projection of a triangle in front of the camera is the triangle of the projected corners);
* otherwise it straddles the near plane: the part at ``z >= NEAR_M`` (a convex polygon, clipped
  exactly) projects into the box of its projected corners; the part at ``z < NEAR_M`` can be met
  only if it enters the box ``|x| <= NEAR_M * tx``, ``|y| <= NEAR_M * ty``, ``z < NEAR_M`` that holds
  every pixel ray's first ``NEAR_M`` of depth (``tx``, ``ty``: the largest ``|x / z|``, ``|y / z|`` of
  a pixel ray). If the near part's bounding box meets that box, the pixels are not bounded
  (:func:`pixel_mask` returns None: cast every pixel).

Each box is widened by ``MARGIN_PX`` pixels, which covers the float32 rounding of the rays and
vertices and Embree's edge tolerance (the same margin as
:func:`pipeline.scene.ground_truth_sample.amodal_person_mask`).
"""
from __future__ import annotations

import numpy as np

from pipeline.camera import Camera

NEAR_M = 0.01  # the near plane of the clipping [m]
BEHIND_M = 1e-4  # corners this far behind the camera plane are behind it for float32 rounding [m]
MARGIN_PX = 2


def _clip_near(tri: np.ndarray, near: float) -> np.ndarray:
    """(<= 4, 3) corners of the convex polygon ``tri`` (3, 3) ∩ {z >= near} (Sutherland-Hodgman)."""
    out = []
    for i in range(3):
        a, b = tri[i], tri[(i + 1) % 3]
        a_in, b_in = a[2] >= near, b[2] >= near
        if a_in:
            out.append(a)
        if a_in != b_in:
            s = (near - a[2]) / (b[2] - a[2])
            p = a + s * (b - a)
            p[2] = near
            out.append(p)
    return np.array(out).reshape(-1, 3)


def _clip_below(tri: np.ndarray, near: float) -> np.ndarray:
    """Corners of ``tri`` ∩ {z <= near} (the mirror of :func:`_clip_near`)."""
    flipped = tri * np.array([1.0, 1.0, -1.0])
    return _clip_near(flipped, -near) * np.array([1.0, 1.0, -1.0])


def pixel_mask(camera: Camera, triangles: np.ndarray) -> np.ndarray | None:
    """(H, W) bool: the pixels whose ray through the pixel centre may meet one of ``triangles``
    (T, 3, 3) world metres (False: it meets none of them); None where that is not bounded (a
    triangle reaches into the camera's first ``NEAR_M`` of depth inside its field of view)."""
    i = camera.intrinsics
    w, h = i.width, i.height
    mask = np.zeros((h, w), dtype=bool)
    tri = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
    if len(tri) == 0:
        return mask
    cfw = camera.camera_from_world
    c = tri @ cfw[:3, :3].T + cfw[:3, 3]  # (T, 3, 3) camera frame
    z = c[..., 2]
    behind = z.max(1) < -BEHIND_M
    front = z.min(1) >= NEAR_M
    straddle = ~behind & ~front
    tx = (max(i.cx, w - 1 - i.cx) + MARGIN_PX) / i.fx
    ty = (max(i.cy, h - 1 - i.cy) + MARGIN_PX) / i.fy
    boxes = [_boxes(c[front], i)]
    for k in np.flatnonzero(straddle):
        near_part = _clip_below(c[k], NEAR_M)
        lo, hi = near_part.min(0), near_part.max(0)
        if lo[0] <= NEAR_M * tx and hi[0] >= -NEAR_M * tx and lo[1] <= NEAR_M * ty and hi[1] >= -NEAR_M * ty:
            return None
        far_part = _clip_near(c[k], NEAR_M)
        if len(far_part):
            boxes.append(_boxes(far_part[None], i))
    b = np.concatenate(boxes, 0)
    b[:, 0] = np.maximum(b[:, 0] - MARGIN_PX, 0)
    b[:, 1] = np.minimum(b[:, 1] + MARGIN_PX, w - 1)
    b[:, 2] = np.maximum(b[:, 2] - MARGIN_PX, 0)
    b[:, 3] = np.minimum(b[:, 3] + MARGIN_PX, h - 1)
    for u0, u1, v0, v1 in b[(b[:, 0] <= b[:, 1]) & (b[:, 2] <= b[:, 3])].tolist():
        mask[v0:v1 + 1, u0:u1 + 1] = True
    return mask


def _boxes(polys: np.ndarray, i) -> np.ndarray:
    """(P, 4) int64 pixel boxes (u0, u1, v0, v1) of the projections of P polygons (P, N, 3) in the
    camera frame, every corner at z >= NEAR_M (floor and ceil of the projected corners' extent)."""
    u = i.fx * polys[..., 0] / polys[..., 2] + i.cx
    v = i.fy * polys[..., 1] / polys[..., 2] + i.cy
    return np.stack([np.floor(u.min(1)), np.ceil(u.max(1)), np.floor(v.min(1)), np.ceil(v.max(1))],
                    1).astype(np.int64).reshape(-1, 4)
