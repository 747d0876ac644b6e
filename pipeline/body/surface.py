"""A down-sampled Anny surface for fast, batched, differentiable point-to-surface distances.

Sensor fusion (``pipeline.estimation.fusion``) needs, for every sample s of a pose distribution and every
measured point m_k, the distance from m_k to the sample's body surface and the closest point on it,
with gradients to the vertices. The full mesh (13,718 vertices, 27,420 triangles) is too costly for
that at S = 64..256 samples on a CPU, so we use a coarse surface whose vertices *are* Anny vertices:

* **Vertices**: ``n`` (default 2,000) vertices of the skin (the largest connected component; the
  eyes and the mouth interior are left out) chosen by farthest-point sampling on the neutral mesh
  (rest pose, phenotype 0.5), seeded at the vertex with the smallest index, so the result is
  deterministic. They keep their Anny indices (``vertex_index``), so a posed sample's coarse
  surface is ``vertices[:, vertex_index]`` and follows pose and phenotype exactly.
* **Triangles**: geodesic Voronoi clustering. Every skin vertex is assigned to its nearest kept
  vertex along the mesh edges (multi-source Dijkstra, edge length weights), so the thighs or the
  fingers never share a cluster across a gap; each full triangle whose three corners lie in three
  different clusters gives the triangle of those three kept vertices (orientation kept, duplicates
  dropped). This is vertex-clustering decimation with geodesic (not grid) clusters: simple, robust,
  needs no extra package, and its vertices stay exact Anny vertices. It is not guaranteed to be a
  closed manifold (a few tiny holes where four clusters meet); for distances that costs nothing
  measurable (see tests: median error vs the full mesh ~1 mm).
* **Queries** (:func:`point_to_surface`): for each (s, k) the ``candidates`` nearest kept vertices
  are found, their incident triangles are the candidate set, the nearest candidate is selected
  without gradient, and the closest point on the selected triangle (Ericson's region test,
  barycentric clamping) is recomputed with gradient. Exact (equal to a brute-force search over all
  triangles) for points near the surface; far points (> ~5 cm) may get a slightly larger distance.

The result is cached in-process and on disk (``$HMR_STUDIO_CACHE/surface/``, default
``~/.cache/hmr-studio/surface/``) keyed on the mesh bytes and the parameters.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib

import numpy as np
import torch

from pipeline.files import atomic_write_with, cache_dir

_KEY_VERSION = 1
DEFAULT_NUM_VERTICES = 2000


@dataclasses.dataclass(frozen=True)
class DownsampledSurface:
    """A coarse body surface over a subset of Anny vertices.

    vertex_index: (n,) int64 Anny vertex index of each kept vertex
    faces:        (F', 3) int64 triangles, indices into ``vertex_index``
    vertex_faces: (n, max_valence) int64 triangles incident to each kept vertex, padded with the
                  vertex's first triangle (so every row is a valid candidate list)
    cluster:      (V,) int64 the kept vertex (index into ``vertex_index``) each Anny vertex belongs
                  to, -1 for vertices outside the skin component
    """

    vertex_index: np.ndarray
    faces: np.ndarray
    vertex_faces: np.ndarray
    cluster: np.ndarray

    @property
    def num_vertices(self) -> int:
        return int(self.vertex_index.shape[0])

    def torch_tensors(self, device=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return _torch_tensors(self, str(device) if device is not None else "cpu")


@functools.lru_cache(maxsize=8)
def _torch_tensors_impl(key: int, device: str, vi: bytes, f: bytes, vf: bytes, shapes) -> tuple:
    vi_t = torch.from_numpy(np.frombuffer(vi, dtype=np.int64).reshape(shapes[0]).copy()).to(device)
    f_t = torch.from_numpy(np.frombuffer(f, dtype=np.int64).reshape(shapes[1]).copy()).to(device)
    vf_t = torch.from_numpy(np.frombuffer(vf, dtype=np.int64).reshape(shapes[2]).copy()).to(device)
    return vi_t, f_t, vf_t


def _torch_tensors(s: DownsampledSurface, device: str):
    return _torch_tensors_impl(
        id(s), device, s.vertex_index.tobytes(), s.faces.tobytes(), s.vertex_faces.tobytes(),
        (s.vertex_index.shape, s.faces.shape, s.vertex_faces.shape),
    )


# ----------------------------------------------------------------------------------------------
# construction


def _largest_component(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices))
    _, labels = connected_components(g, directed=False)
    counts = np.bincount(labels)
    return labels == counts.argmax()


def farthest_point_sampling(points: np.ndarray, n: int, start: int = 0) -> np.ndarray:
    """Indices of ``n`` points chosen greedily farthest from those chosen so far (deterministic)."""
    points = np.asarray(points, dtype=np.float64)
    chosen = np.empty(n, dtype=np.int64)
    chosen[0] = start
    d = np.sum((points - points[start]) ** 2, 1)
    for i in range(1, n):
        j = int(np.argmax(d))
        chosen[i] = j
        d = np.minimum(d, np.sum((points - points[j]) ** 2, 1))
    return chosen


def build_downsampled_surface(vertices: np.ndarray, faces: np.ndarray, n_vertices: int = DEFAULT_NUM_VERTICES) -> DownsampledSurface:
    """The coarse surface of a mesh (see the module docstring); deterministic."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    V = len(vertices)
    skin = _largest_component(faces, V)
    skin_idx = np.flatnonzero(skin)
    kept = skin_idx[farthest_point_sampling(vertices[skin_idx], n_vertices, start=0)]
    kept = np.sort(kept)  # order by Anny index (deterministic, cache friendly)

    # geodesic Voronoi clusters on the skin's edge graph
    fskin = faces[skin[faces].all(1)]
    e = np.concatenate([fskin[:, [0, 1]], fskin[:, [1, 2]], fskin[:, [2, 0]]])
    w = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1)
    g = coo_matrix((w, (e[:, 0], e[:, 1])), shape=(V, V)).tocsr()
    g = g.maximum(g.T)
    _, _, sources = dijkstra(g, directed=False, indices=kept, min_only=True, return_predecessors=True)
    pos = np.full(V, -1, dtype=np.int64)
    pos[kept] = np.arange(len(kept))
    cluster = np.where(sources >= 0, pos[np.maximum(sources, 0)], -1)
    cluster[~skin] = -1

    cf = cluster[fskin]  # (F, 3)
    distinct = (cf[:, 0] != cf[:, 1]) & (cf[:, 1] != cf[:, 2]) & (cf[:, 0] != cf[:, 2]) & (cf >= 0).all(1)
    tri = cf[distinct]
    # drop duplicates (same vertex set), keeping the first occurrence's orientation
    key = np.sort(tri, 1)
    _, first = np.unique(key, axis=0, return_index=True)
    tri = tri[np.sort(first)]

    # incident triangles per kept vertex, padded with the first one
    n = len(kept)
    inc = [[] for _ in range(n)]
    for f, (a, b, c) in enumerate(tri):
        inc[a].append(f)
        inc[b].append(f)
        inc[c].append(f)
    for i in range(n):  # a kept vertex without triangles borrows those of the nearest one with some
        if not inc[i]:
            d = np.linalg.norm(vertices[kept] - vertices[kept[i]], axis=1)
            j = next(j for j in np.argsort(d) if inc[j])
            inc[i] = list(inc[j])
    maxval = max(len(x) for x in inc)
    vf = np.array([x + [x[0]] * (maxval - len(x)) for x in inc], dtype=np.int64)
    return DownsampledSurface(kept.astype(np.int64), tri.astype(np.int64), vf, cluster)


@functools.lru_cache(maxsize=4)
def _downsampled_surface_cached(n_vertices: int) -> DownsampledSurface:
    from pipeline.body.model import BodyModel, BodyParams

    # built on the CPU whatever the default device: the surface is numpy arrays (their tensors on a
    # device: ``DownsampledSurface.torch_tensors(device)``)
    with torch.device("cpu"), torch.no_grad():
        model = BodyModel()
        v = model(BodyParams.neutral(1)).vertices[0].double().cpu().numpy()
    faces = model.faces
    h = hashlib.sha256()
    h.update(f"v{_KEY_VERSION} n{n_vertices}".encode())
    h.update(np.ascontiguousarray(np.round(v, 6)).tobytes())
    h.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    path = cache_dir("surface") / f"{h.hexdigest()[:32]}.npz"
    if path.exists():
        try:
            d = np.load(path)
            return DownsampledSurface(d["vertex_index"], d["faces"], d["vertex_faces"], d["cluster"])
        except Exception:  # a corrupt cache file: rebuild
            pass
    surf = build_downsampled_surface(v, faces, n_vertices)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_with(path, lambda f: np.savez(f, vertex_index=surf.vertex_index, faces=surf.faces,
                                                   vertex_faces=surf.vertex_faces, cluster=surf.cluster))
    except OSError:
        pass
    return surf


def downsampled_surface(n_vertices: int = DEFAULT_NUM_VERTICES) -> DownsampledSurface:
    """The cached coarse Anny surface with ``n_vertices`` kept vertices (deterministic)."""
    return _downsampled_surface_cached(int(n_vertices))


# ----------------------------------------------------------------------------------------------
# queries


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a * b).sum(-1)


def _safe_div(num: torch.Tensor, den: torch.Tensor) -> torch.Tensor:
    ok = den.abs() > 1e-20
    return torch.where(ok, num / torch.where(ok, den, torch.ones_like(den)), torch.zeros_like(num))


def closest_point_on_triangle(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """Closest point to ``p`` on triangle (a, b, c), all (..., 3), broadcast; Ericson's region test
    (Real-Time Collision Detection, 5.1.5) with clamped barycentric coordinates. Differentiable
    (piecewise smooth); degenerate triangles fall back to a vertex or an edge."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    bp = p - b
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    cp = p - c
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    # interior (default)
    den = va + vb + vc
    v_in = _safe_div(vb, den)
    w_in = _safe_div(vc, den)
    v, w = v_in, w_in
    # edge BC
    e_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    t_bc = _safe_div(d4 - d3, (d4 - d3) + (d5 - d6))
    v = torch.where(e_bc, 1 - t_bc, v)
    w = torch.where(e_bc, t_bc, w)
    # edge AC
    e_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    t_ac = _safe_div(d2, d2 - d6)
    v = torch.where(e_ac, torch.zeros_like(v), v)
    w = torch.where(e_ac, t_ac, w)
    # edge AB
    e_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    t_ab = _safe_div(d1, d1 - d3)
    v = torch.where(e_ab, t_ab, v)
    w = torch.where(e_ab, torch.zeros_like(w), w)
    # vertex C
    r_c = (d6 >= 0) & (d5 <= d6)
    v = torch.where(r_c, torch.zeros_like(v), v)
    w = torch.where(r_c, torch.ones_like(w), w)
    # vertex B
    r_b = (d3 >= 0) & (d4 <= d3)
    v = torch.where(r_b, torch.ones_like(v), v)
    w = torch.where(r_b, torch.zeros_like(w), w)
    # vertex A
    r_a = (d1 <= 0) & (d2 <= 0)
    v = torch.where(r_a, torch.zeros_like(v), v)
    w = torch.where(r_a, torch.zeros_like(w), w)
    return a + ab * v[..., None] + ac * w[..., None]


def _first_occurrences(cand: torch.Tensor) -> torch.Tensor:
    """(R, U) each row's distinct triangle ids of ``cand`` (R, C) in the order of their first
    occurrence, rows with fewer than U padded with their first id. The argmin of a per-triangle
    distance over it (its first minimum) is the triangle the first minimum over ``cand`` names:
    a repeated triangle repeats its distance exactly, so only first occurrences can win. Neighbouring
    vertices share triangles (and ``vertex_faces`` pads with repeats): ~28 of the 80 are distinct."""
    C = cand.shape[1]
    ids, order = torch.sort(cand, dim=1, stable=True)  # equal ids keep their positions' order
    first = torch.ones_like(ids, dtype=torch.bool)
    first[:, 1:] = ids[:, 1:] != ids[:, :-1]
    pos = torch.where(first, order, torch.full_like(order, C))  # the first position of each id, C for repeats
    pos = torch.sort(pos, dim=1).values[:, : int(first.sum(1).max())]
    pos = torch.where(pos < C, pos, pos[:, :1])
    return cand.gather(1, pos)


def point_to_surface(
    vertices: torch.Tensor,
    points: torch.Tensor,
    surface: DownsampledSurface | None = None,
    candidates: int = 8,
    return_faces: bool = False,
):
    """Distances from points to each sample's coarse body surface.

    vertices: (S, n, 3) the kept vertices (``vertices_full[:, surface.vertex_index]``) or
              (S, V, 3) full Anny vertices (gathered here)
    points:   (K, 3) the same points for every sample, or (S, K, 3) per sample
    Returns ``distances (S, K)`` and ``closest (S, K, 3)`` (and the selected triangle (S, K) index
    into ``surface.faces`` if ``return_faces``); differentiable w.r.t. ``vertices`` and ``points``.
    """
    surface = surface or downsampled_surface()
    vi, faces, vfaces = surface.torch_tensors(vertices.device)
    if vertices.shape[1] != surface.num_vertices:
        vertices = vertices[:, vi]
    S = vertices.shape[0]
    points = points.to(dtype=vertices.dtype, device=vertices.device)
    pts = points.expand(S, -1, -1) if points.dim() == 3 else points[None].expand(S, -1, -1)
    K = pts.shape[1]
    with torch.no_grad():
        vd, pd = vertices.detach(), pts.detach()
        d2 = torch.cdist(pd, vd)  # (S, K, n)
        c = min(int(candidates), vd.shape[1])
        near = d2.topk(c, dim=-1, largest=False).indices  # (S, K, c)
        cand = _first_occurrences(vfaces[near].reshape(S * K, -1)).reshape(S, K, -1)  # (S, K, U) triangle ids
        tri = faces[cand]  # (S, K, U, 3)
        sidx = torch.arange(S, device=vd.device)[:, None, None, None]
        corners = vd[sidx, tri]  # (S, K, U, 3, 3)
        q = closest_point_on_triangle(pd[:, :, None], corners[..., 0, :], corners[..., 1, :], corners[..., 2, :])
        best = ((q - pd[:, :, None]) ** 2).sum(-1).argmin(-1)  # (S, K)
        face = cand.gather(2, best[..., None])[..., 0]  # (S, K)
    tri = faces[face]  # (S, K, 3)
    sidx = torch.arange(S, device=vertices.device)[:, None, None]
    corners = vertices[sidx, tri]  # (S, K, 3, 3)
    closest = closest_point_on_triangle(pts, corners[..., 0, :], corners[..., 1, :], corners[..., 2, :])
    dist = torch.sqrt(((closest - pts) ** 2).sum(-1).clamp_min(1e-12))
    if return_faces:
        return dist, closest, face
    return dist, closest


def nearest_vertex(vertices: torch.Tensor, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(S, N, 3) vertices, (K, 3) or (S, K, 3) points -> distances (S, K), nearest vertices (S, K, 3)
    (the paper's w_k = argmin_i |v_i - m_k|, eq. 12)."""
    S = vertices.shape[0]
    pts = points.to(dtype=vertices.dtype, device=vertices.device)
    pts = pts.expand(S, -1, -1) if pts.dim() == 3 else pts[None].expand(S, -1, -1)
    with torch.no_grad():
        idx = torch.cdist(pts.detach(), vertices.detach()).argmin(-1)  # (S, K)
    w = vertices.gather(1, idx[..., None].expand(-1, -1, 3))
    return torch.linalg.norm(w - pts, dim=-1), w


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals of ``vertices`` (V, 3) and ``faces`` (F, 3) int:
    outward for a counter-clockwise wound mesh such as Anny's; (0, 0, 0) for an unused vertex."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length = 2 x area
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
