"""Ground truth of one generated sample that is cheaper than a second full-image pass (numpy; no bpy).

:func:`amodal_person_mask` gives the person's amodal mask (the pixels whose ray hits the person
when every other object is removed) from the visible mask of the full scene's pass plus rays
through only the pixels that can still be amodal: those inside the bounding box of the person's
projected vertices that are not already the visible person. The result equals a full-image pass
against the person alone, pixel for pixel:

* a pixel whose first hit in the full scene is a person triangle hits that same triangle (the
  same float32 ray and vertices) against the person alone;
* a ray through a pixel centre hits a triangle lying in front of the camera only inside the
  triangle's projection, hence inside the box of the projected vertices (a 2-pixel margin covers
  Embree's edge tolerance); if any vertex lies within 1 cm of the camera plane or behind it, the
  projection is unbounded and every non-visible pixel is cast.
"""
from __future__ import annotations

import numpy as np

from pipeline.camera import Camera
from pipeline.visibility.raycast import RayCaster

BOX_MARGIN_PX = 2
MIN_DEPTH_M = 0.01


def amodal_person_mask(camera: Camera, person: RayCaster, vertices: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels whose ray through the pixel centre hits ``person`` (a caster of the
    person's mesh alone, mesh 0).

    vertices: (V, 3) world metres, the person's mesh vertices (those of ``person``);
    visible: (H, W) bool, the pixels whose first hit in the full scene is the person.
    """
    w, h = camera.intrinsics.width, camera.intrinsics.height
    visible = np.asarray(visible, dtype=bool)
    if visible.shape != (h, w):
        raise ValueError(f"amodal_person_mask: visible mask has shape {visible.shape}, expected {(h, w)}")
    out = visible.copy()
    uv, z = camera.project(vertices)
    if len(z) and np.all(z > MIN_DEPTH_M):
        u0 = max(int(np.floor(uv[:, 0].min())) - BOX_MARGIN_PX, 0)
        u1 = min(int(np.ceil(uv[:, 0].max())) + BOX_MARGIN_PX, w - 1)
        v0 = max(int(np.floor(uv[:, 1].min())) - BOX_MARGIN_PX, 0)
        v1 = min(int(np.ceil(uv[:, 1].max())) + BOX_MARGIN_PX, h - 1)
        if u0 > u1 or v0 > v1:
            return out  # the person projects outside the image
    else:
        u0, u1, v0, v1 = 0, w - 1, 0, h - 1
    box = np.zeros((h, w), dtype=bool)
    box[v0:v1 + 1, u0:u1 + 1] = True
    todo = np.flatnonzero((box & ~visible).ravel())
    if len(todo):
        origin, dirs = camera.pixel_rays()
        hits = person.cast(origin, dirs[todo])
        out.ravel()[todo[hits.hit]] = True
    return out
