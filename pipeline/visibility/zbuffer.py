"""Fast vectorised z-buffer visibility of a mesh's vertices from pinhole cameras (numpy only).

The paper's f_visible (eq. 7): a vertex is visible from a camera when it projects inside the image
and is not self-occluded, decided by a z-buffer over the mesh's faces. Here:

1. every camera's image is rasterised at a reduced resolution (``scale`` = 4: 160 x 120 for the
   HSR's 640 x 480) with a vectorised bounding-box rasteriser: back faces are culled (the mesh is
   closed and wound counter-clockwise seen from outside, as Anny's is, so the first surface on any
   ray is a front face), each remaining triangle enumerates the low-res pixel centres of its
   bounding box (grouped by box size, so the arrays stay dense), keeps those inside it, and
   writes its inverse depth (1/z is affine in screen space, so this is perspective-exact) packed
   with the triangle's id into an int64: one ``np.maximum.at`` gives every pixel its nearest
   triangle;
2. a vertex is tested at its nearest low-res pixel centre against **the plane of the triangle that
   won that pixel, evaluated at the vertex's own sub-pixel position** (not against the pixel's
   depth): where the vertex's own surface won, the test is exact whatever the slope; where an
   occluder won, its plane lies well in front. Visible iff in frame (``Camera.in_frame``'s
   full-resolution convention) and ``z_vertex <= z_plane + tolerance_m``, or no triangle covers the
   pixel (the vertex sits on the silhouette).

Against an exact Embree ray test (pipeline.visibility.ground_truth.vertex_visibility, 1 mm) on the standing
Anny body from the 24 candidate views at 0.7 m the agreement is ~98 % of all vertices and ~95-96 %
of the in-frame ones (F1 of the visible set ~0.93); disagreements lie within about half a low-res
pixel of silhouettes and occluding contours. See docs/active_measurement.md for timings.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from pipeline.camera import Camera

DEFAULT_SCALE = 4
DEFAULT_TOLERANCE_M = 0.005
NEAR_M = 1e-3  # vertices closer than this to the camera plane (or behind it) are never visible
_ID_BITS = 23  # low bits of a buffer code: the (view, triangle) pair; the high bits: quantised 1/z
_IZ_QUANT = float(2**20)  # 1/z quantum 2^-20 /m: a depth step of z^2 * 1e-6 m (1 um at 1 m)
_EMPTY = np.int64(0)
# triangle bounding boxes (in low-res pixels, extent - 1) are rasterised in groups of these sizes
_EXTENT_GROUPS = (0, 1, 2, 3, 4, 5, 7, 11, 15)
_F32 = np.float32


@dataclasses.dataclass
class Raster:
    """Low-res z-buffers of one mesh from N cameras.

    codes:  (N, h, w) int64: 0 where no triangle covers the pixel centre, else
            ``quantised(1/z) << 23 | pair`` of the nearest triangle
    view, face: (P,) the camera and the triangle of each rasterised pair
    plane:  (P, 3) float32 (A, B, C): the pair's inverse depth ``1/z = A U + B V + C`` at low-res pixel
            coordinates (U, V) (pixel centres at integers)
    U, V, z: (N, Vn) the vertices' low-res pixel coordinates and depths along the optical axis
    in_frame: (N, Vn) bool, ``Camera.in_frame`` at full resolution
    scale:  the reduction factor
    """

    codes: np.ndarray
    view: np.ndarray
    face: np.ndarray
    plane: np.ndarray
    U: np.ndarray
    V: np.ndarray
    z: np.ndarray
    in_frame: np.ndarray
    scale: int

    def depth(self) -> np.ndarray:
        """(N, h, w) float depth along the optical axis at each low-res pixel centre, inf where empty."""
        iz = (self.codes >> _ID_BITS).astype(np.float64) / _IZ_QUANT
        with np.errstate(divide="ignore"):
            return np.where(self.codes != _EMPTY, 1.0 / iz, np.inf)

    def visible_faces(self) -> np.ndarray:
        """(K, 2) int: the (view, face) pairs that won at least one pixel (the paper's visible faces)."""
        won = np.unique(self.codes[self.codes != _EMPTY] & ((1 << _ID_BITS) - 1))
        return np.stack([self.view[won], self.face[won]], 1)


def _projections(cameras: Sequence[Camera], scale: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Per camera: (3, 4) low-res projection rows, image size in low-res pixels (float), buffer size."""
    s = 1.0 / scale
    P, sizes = [], []
    for cam in cameras:
        k = cam.intrinsics
        Kl = np.array([[k.fx * s, 0.0, (k.cx + 0.5) * s - 0.5], [0.0, k.fy * s, (k.cy + 0.5) * s - 0.5], [0.0, 0.0, 1.0]])
        P.append(Kl @ cam.camera_from_world[:3, :])
        sizes.append((k.width * s, k.height * s))
    sizes = np.asarray(sizes)
    w = int(math.ceil(sizes[:, 0].max() - 1e-9))
    h = int(math.ceil(sizes[:, 1].max() - 1e-9))
    return np.stack(P), sizes[:, 0], sizes[:, 1], w, h


def rasterize(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera], scale: int = DEFAULT_SCALE) -> Raster:
    """Rasterise the mesh's front faces into a low-res z-buffer per camera (see the module doc)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    nv, nf, n = len(vertices), len(faces), len(cameras)
    if n == 0:
        raise ValueError("rasterize: no cameras")
    if n * nf >= 2**_ID_BITS:
        raise ValueError(f"rasterize: {n} views x {nf} faces exceed {2**_ID_BITS} pairs; split the views")
    Pm, wl, hl, w, h = _projections(cameras, scale)
    A = Pm.reshape(3 * n, 4).T.astype(_F32)  # (4, 3N)
    pc = (vertices.astype(_F32) @ A[:3] + A[3]).T.reshape(n, 3, nv)
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        iz = np.where(z > NEAR_M, 1.0 / z, np.nan).astype(_F32)
    U = pc[:, 0] * iz
    V = pc[:, 1] * iz
    with np.errstate(invalid="ignore"):
        in_frame = (z > NEAR_M) & (U >= -0.5) & (U < wl[:, None] - 0.5) & (V >= -0.5) & (V < hl[:, None] - 0.5)
        # candidate triangles: front-facing, and a corner near the image (triangles span <= ~16 px)
        near = (U >= -16) & (U < wl[:, None] + 16) & (V >= -16) & (V < hl[:, None] + 16)
    f0, f1, f2 = (np.ascontiguousarray(faces[:, i], dtype=np.intp) for i in range(3))
    p0 = vertices[f0]
    normal = np.cross(vertices[f1] - p0, vertices[f2] - p0)
    eyes = np.stack([c.position for c in cameras])
    front = (eyes.astype(_F32) @ normal.T.astype(_F32)) > (normal * p0).sum(1).astype(_F32)[None]
    front &= np.take(near, f0, axis=1) | np.take(near, f1, axis=1) | np.take(near, f2, axis=1)
    pair_flat = np.flatnonzero(front)
    view, face = np.divmod(pair_flat, nf)
    base = view * nv
    c0, c1, c2 = base + f0[face], base + f1[face], base + f2[face]
    Uf, Vf, Zf = U.reshape(-1), V.reshape(-1), iz.reshape(-1)
    u0, u1, u2 = Uf[c0], Uf[c1], Uf[c2]
    v0, v1, v2 = Vf[c0], Vf[c1], Vf[c2]
    q0, q1, q2 = Zf[c0], Zf[c1], Zf[c2]
    x0 = np.maximum(np.ceil(np.minimum(np.minimum(u0, u1), u2)), 0)
    x1 = np.minimum(np.floor(np.maximum(np.maximum(u0, u1), u2)), w - 1)
    y0 = np.maximum(np.ceil(np.minimum(np.minimum(v0, v1), v2)), 0)
    y1 = np.minimum(np.floor(np.maximum(np.maximum(v0, v1), v2)), h - 1)
    # keep the pairs whose box holds a pixel centre (about half at 1/4 resolution)
    with np.errstate(invalid="ignore"):
        keep = np.flatnonzero((x1 >= x0) & (y1 >= y0) & np.isfinite(q0 + q1 + q2))
    view, face = view[keep], face[keep]
    u0, u1, u2, v0, v1, v2, q0, q1, q2, x0, x1, y0, y1 = (
        a[keep] for a in (u0, u1, u2, v0, v1, v2, q0, q1, q2, x0, x1, y0, y1))
    with np.errstate(divide="ignore", invalid="ignore"):
        ia = 1.0 / ((u1 - u0) * (v2 - v0) - (u2 - u0) * (v1 - v0))
        ia[~np.isfinite(ia)] = 0.0  # degenerate on screen: b1 = b2 = 0 would pass; keep it out below
        # barycentrics b1 = a1 U + c1 V + d1, b2 = a2 U + c2 V + d2; inverse depth plane A U + B V + C
        a1, c1_, a2, c2_ = (v2 - v0) * ia, (u0 - u2) * ia, (v0 - v1) * ia, (u1 - u0) * ia
        d1, d2 = -(a1 * u0 + c1_ * v0), -(a2 * u0 + c2_ * v0)
        d1[ia == 0] = -1.0
        dq1, dq2 = q1 - q0, q2 - q0
        plane = np.stack([a1 * dq1 + a2 * dq2, c1_ * dq1 + c2_ * dq2, q0 + d1 * dq1 + d2 * dq2], 1)
    # bounding-box groups: each axis's extent rounded up to a class, so that every group is a dense
    # (P, (kx + 1) (ky + 1)) block with little padding; one stable (radix) sort splits them
    cls = np.asarray(_EXTENT_GROUPS, dtype=_F32)
    nc = len(cls) + 1
    gx = np.searchsorted(cls, x1 - x0)
    gy = np.searchsorted(cls, y1 - y0)
    group = (gx * nc + gy).astype(np.int16)
    order = np.argsort(group, kind="stable")
    bounds = np.flatnonzero(np.diff(group[order])) + 1
    keys, codes = [], []
    eps = _F32(-1e-4)
    for sel in np.split(order, bounds):
        if len(sel) == 0:
            continue
        g = int(group[sel[0]])
        kx = int(cls[g // nc]) if g // nc < len(cls) else int((x1 - x0)[sel].max())
        ky = int(cls[g % nc]) if g % nc < len(cls) else int((y1 - y0)[sel].max())
        _draw(sel, kx, ky, x0, y0, x1, y1, a1, c1_, d1, a2, c2_, d2, plane, view, w, h, eps, keys, codes)
    buf = np.zeros(n * w * h, np.int64)
    if keys:
        np.maximum.at(buf, np.concatenate(keys), np.concatenate(codes))
    return Raster(buf.reshape(n, h, w), view, face, plane.astype(_F32), U, V, z, in_frame, scale)


def _draw(sel, kx, ky, x0, y0, x1, y1, a1, c1, d1, a2, c2, d2, plane, view, w, h, eps, keys, codes) -> None:
    """Rasterise the pairs ``sel`` whose boxes span at most (kx + 1) x (ky + 1) pixel centres."""
    off_y, off_x = np.divmod(np.arange((kx + 1) * (ky + 1), dtype=np.int32), kx + 1)
    px = x0[sel, None] + off_x.astype(_F32)
    py = y0[sel, None] + off_y.astype(_F32)
    b1 = a1[sel, None] * px + c1[sel, None] * py + d1[sel, None]
    b2 = a2[sel, None] * px + c2[sel, None] * py + d2[sel, None]
    inside = (b1 >= eps) & (b2 >= eps) & (b1 + b2 <= 1 - eps)
    if kx > 0:
        inside &= px <= x1[sel, None]
    if ky > 0:
        inside &= py <= y1[sel, None]
    r, c = np.nonzero(inside)
    if len(r) == 0:
        return
    s = sel[r]
    pxr, pyr = px[r, c], py[r, c]
    izp = plane[s, 0] * pxr + plane[s, 1] * pyr + plane[s, 2]
    keys.append(view[s] * (w * h) + (pyr * w + pxr).astype(np.int64))
    codes.append((np.maximum(izp, 0) * _IZ_QUANT).astype(np.int64) << _ID_BITS | s)


def _winning_inverse_depth(r: Raster, views: np.ndarray, U: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For M points at low-res pixel coordinates (U, V) (M,) in ``views`` (M,): drawn (M,) bool, whether a
    triangle covers the nearest pixel, and izw (drawn.sum(),): the inverse depth of that pixel's winning
    triangle's plane at (U, V)."""
    n, h, w = r.codes.shape
    iu = np.clip(np.rint(U), 0, w - 1).astype(np.int64)
    iv = np.clip(np.rint(V), 0, h - 1).astype(np.int64)
    code = r.codes.reshape(-1)[views * (w * h) + iv * w + iu]
    drawn = code != _EMPTY
    win = code[drawn] & ((1 << _ID_BITS) - 1)
    return drawn, r.plane[win, 0] * U[drawn] + r.plane[win, 1] * V[drawn] + r.plane[win, 2]


def vertex_visibility_from_raster(r: Raster, tolerance_m: float = DEFAULT_TOLERANCE_M) -> np.ndarray:
    """(N, V) bool: in frame and not hidden by the triangle that won the vertex's nearest pixel."""
    vi, ii = np.nonzero(r.in_frame)
    U, V, z = r.U[vi, ii], r.V[vi, ii], r.z[vi, ii]
    drawn, izw = _winning_inverse_depth(r, vi, U, V)  # a vertex whose pixel no triangle covers is not hidden
    # z <= 1/izw + tol  <=>  z * izw <= 1 + tol * izw   (izw > 0)
    seen = np.ones(len(vi), bool)
    seen[drawn] = z[drawn] * izw <= 1.0 + tolerance_m * izw
    out = np.zeros(r.in_frame.shape, bool)
    out[vi, ii] = seen
    return out


def visible_vertices(
    vertices: np.ndarray,
    faces: np.ndarray,
    cameras: Sequence[Camera],
    scale: int = DEFAULT_SCALE,
    tolerance_m: float = DEFAULT_TOLERANCE_M,
) -> np.ndarray:
    """(N_views, V) bool f_visible (paper eq. 7) of ``vertices`` (V, 3) of the closed mesh ``faces``
    (F, 3) from each of ``cameras``: in the frame and not self-occluded (z-buffer at 1/``scale``
    resolution, ``tolerance_m`` in depth). Cameras may have different intrinsics."""
    return vertex_visibility_from_raster(rasterize(vertices, faces, cameras, scale), tolerance_m)


def point_visibility_from_raster(
    r: Raster, cameras: Sequence[Camera], points: np.ndarray, under_skin_m: np.ndarray, margin_m: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points inside the rasterised body (joints, keypoints), by the ground-truth rule of
    ``pipeline.visibility.ground_truth.point_flags`` on the z-buffer instead of a ray cast: a point
    is hidden when the surface that won its nearest low-res pixel lies farther in front of it
    along its sight line than its depth under the skin plus ``margin_m``.

    r: the raster of the body from ``cameras`` (N); points: (P, 3) [m]; under_skin_m: (P,) [m].
    Returns in_frame (N, P) bool (full-resolution convention), visible (N, P) bool (in frame and
    not hidden), depth (N, P) [m] along each camera's optical axis. Other objects than the
    rasterised mesh are not seen here (the caller adds the map's sight lines)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    under = np.asarray(under_skin_m, dtype=np.float64).reshape(-1)
    if len(under) != len(points):
        raise ValueError(f"point_visibility_from_raster: {len(under)} depths under the skin for {len(points)} points")
    n, h, w = r.codes.shape
    if len(cameras) != n:
        raise ValueError(f"point_visibility_from_raster: {len(cameras)} cameras for a raster of {n} views")
    in_frame = np.zeros((n, len(points)), bool)
    visible = np.zeros((n, len(points)), bool)
    depth = np.zeros((n, len(points)))
    s = 1.0 / r.scale
    for k, cam in enumerate(cameras):
        uv, z = cam.project(points)
        depth[k] = z
        inf = cam.in_frame(uv, z)
        in_frame[k] = inf
        idx = np.flatnonzero(inf)
        if len(idx) == 0:
            continue
        U = (uv[idx, 0] + 0.5) * s - 0.5
        V = (uv[idx, 1] + 0.5) * s - 0.5
        drawn, izw = _winning_inverse_depth(r, np.full(len(idx), k), U, V)  # a pixel no triangle covers hides nothing
        izw = izw.astype(np.float64)
        seen = np.ones(len(idx), bool)
        zi = z[idx][drawn]
        with np.errstate(divide="ignore"):
            z_surf = np.where(izw > 0, 1.0 / izw, np.inf)
        ray_per_axis = np.linalg.norm(points[idx][drawn] - cam.position, axis=1) / zi
        seen[drawn] = (zi - z_surf) * ray_per_axis <= under[idx][drawn] + margin_m
        visible[k, idx] = seen
    return in_frame, visible, depth
