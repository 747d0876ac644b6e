"""Embree scenes whose BVH is refit when their vertices move: the training-data generator casts
many views of many bodies of one topology, and a refit (~0.25 ms) is far cheaper than building a
``RayCaster`` per body (15-60 ms: embreex copies every vertex in Python, and each scene makes a new
device).

Embree's C API is called through ``ctypes``, on the very library the ``embreex`` wheel ships; one
device (one thread) serves every scene; vertex buffers are shared with numpy (no copy). Hits
(distance, mesh, triangle) equal :class:`pipeline.visibility.raycast.RayCaster`'s for the same
float32 triangles (tests/pipeline/estimation/test_training_data.py). When the library cannot be
loaded, :func:`embree` returns None and callers fall back on ``RayCaster``.
"""
from __future__ import annotations

import ctypes
import functools
import pathlib
from typing import Sequence

import numpy as np

from pipeline.visibility.raycast import RayHits

_RTC_FORMAT_UINT3, _RTC_FORMAT_FLOAT3 = 0x5003, 0x9003
_RTC_BUFFER_INDEX, _RTC_BUFFER_VERTEX = 0, 1
_RTC_GEOMETRY_TRIANGLE = 0
_RTC_BUILD_QUALITY_REFIT = 3
_RTC_SCENE_FLAG_DYNAMIC, _RTC_SCENE_FLAG_ROBUST = 1 << 0, 1 << 2
_RTC_BUILD_QUALITY_LOW = 0
_INVALID = 0xFFFFFFFF


class _Embree:
    """Embree's C API (the library the ``embreex`` wheel ships), for scenes whose vertex buffers
    are shared with numpy and whose BVHs are refit when the vertices move.

    ``embreex.mesh_construction.TriangleMesh`` copies vertices and indices element by element in
    Python (~40 ms for the 27,420-triangle body on this CPU), and every ``EmbreeScene`` makes a new
    device; here one device (one thread) serves every scene, buffers are shared (no copy) and a
    body's BVH is refit in ~0.2 ms. Rays and hits are Embree's own, so results equal ``RayCaster``'s
    for the same float32 triangles (tested)."""

    def __init__(self):
        import embreex

        libs = pathlib.Path(embreex.__file__).resolve().parent.parent / "embreex.libs"
        found = sorted(libs.glob("libembree4*.so*")) if libs.is_dir() else []
        if not found:
            raise OSError(f"no libembree4 in {libs}")
        L = ctypes.CDLL(str(found[0]))
        vp, u = ctypes.c_void_p, ctypes.c_uint
        for name, res, args in [
            ("rtcNewDevice", vp, [ctypes.c_char_p]), ("rtcNewScene", vp, [vp]), ("rtcNewGeometry", vp, [vp, ctypes.c_int]),
            ("rtcSetSharedGeometryBuffer", None, [vp, ctypes.c_int, u, ctypes.c_int, vp, ctypes.c_size_t,
                                                  ctypes.c_size_t, ctypes.c_size_t]),
            ("rtcSetGeometryBuildQuality", None, [vp, ctypes.c_int]), ("rtcCommitGeometry", None, [vp]),
            ("rtcAttachGeometry", u, [vp, vp]), ("rtcReleaseGeometry", None, [vp]), ("rtcUpdateGeometryBuffer", None, [vp, ctypes.c_int, u]),
            ("rtcSetSceneFlags", None, [vp, ctypes.c_int]), ("rtcSetSceneBuildQuality", None, [vp, ctypes.c_int]), ("rtcCommitScene", None, [vp]), ("rtcReleaseScene", None, [vp]),
            ("rtcIntersect16", None, [vp, vp, vp, vp]), ("rtcGetDeviceError", ctypes.c_int, [vp]),
        ]:
            fn = getattr(L, name)
            fn.restype, fn.argtypes = res, args
        self.lib = L
        self.device = L.rtcNewDevice(b"threads=1,set_affinity=0")
        if not self.device:
            raise OSError("rtcNewDevice failed")

    def check(self, what: str):
        err = self.lib.rtcGetDeviceError(self.device)
        if err:
            raise RuntimeError(f"Embree error {err} in {what}")


@functools.lru_cache(maxsize=1)
def embree() -> _Embree | None:
    try:
        return _Embree()
    except (OSError, AttributeError, ImportError):
        return None


def refit_available() -> bool:
    """True when the refit Embree scenes can be used (the Embree library could be loaded)."""
    return embree() is not None


class RefitScene:
    """Triangle meshes with fixed topology in one Embree scene; ``update`` moves their vertices and
    refits the BVH. Mesh i has geometry id i (as ``RayCaster``'s mesh index)."""

    def __init__(self, emb: _Embree, meshes: Sequence[tuple[np.ndarray, np.ndarray]]):
        L = emb.lib
        self._emb = emb
        self.scene = L.rtcNewScene(emb.device)
        # dynamic + low build quality: a commit after moving vertices only refits (~0.2 ms, not ~10 ms)
        L.rtcSetSceneFlags(self.scene, _RTC_SCENE_FLAG_ROBUST | _RTC_SCENE_FLAG_DYNAMIC)
        L.rtcSetSceneBuildQuality(self.scene, _RTC_BUILD_QUALITY_LOW)
        self._vb, self._fb, self._geoms, self.shapes = [], [], [], []
        for i, (v, f) in enumerate(meshes):
            vb = np.zeros((len(v) + 1, 3), np.float32)  # one spare vertex: Embree reads 16 bytes per vertex
            vb[:-1] = v
            fb = np.ascontiguousarray(f, dtype=np.uint32)
            g = L.rtcNewGeometry(emb.device, _RTC_GEOMETRY_TRIANGLE)
            L.rtcSetSharedGeometryBuffer(g, _RTC_BUFFER_VERTEX, 0, _RTC_FORMAT_FLOAT3, vb.ctypes.data, 0, 12, len(v))
            L.rtcSetSharedGeometryBuffer(g, _RTC_BUFFER_INDEX, 0, _RTC_FORMAT_UINT3, fb.ctypes.data, 0, 12, len(fb))
            L.rtcSetGeometryBuildQuality(g, _RTC_BUILD_QUALITY_REFIT)
            L.rtcCommitGeometry(g)
            gid = L.rtcAttachGeometry(self.scene, g)
            if gid != i:
                raise RuntimeError(f"Embree gave geometry id {gid} to mesh {i}")
            self._vb.append(vb)
            self._fb.append(fb)
            self._geoms.append(g)
            self.shapes.append((len(v), len(fb)))
        L.rtcCommitScene(self.scene)
        emb.check("building a scene")

    def update(self, meshes: Sequence[tuple[np.ndarray, np.ndarray]]) -> None:
        L = self._emb.lib
        for i, (v, _f) in enumerate(meshes):
            self._vb[i][:-1] = v
            L.rtcUpdateGeometryBuffer(self._geoms[i], _RTC_BUFFER_VERTEX, 0)
            L.rtcCommitGeometry(self._geoms[i])
        L.rtcCommitScene(self.scene)

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        """First hits of ``origin + t * direction`` (t > 0), as ``RayCaster.cast``: packets of 16."""
        d = np.asarray(directions, dtype=np.float32)
        o = np.broadcast_to(np.asarray(origins, dtype=np.float32), d.shape)
        n = len(d)
        npk = max(1, (n + 15) // 16)
        buf = _aligned((npk, 32, 16), np.float32)  # RTCRayHit16: 12 ray rows, then the hit rows
        rows = buf.reshape(npk, 32, 16)
        flat = rows.reshape(npk, 32 * 16)
        pad = npk * 16
        for r, src in ((0, o[:, 0]), (1, o[:, 1]), (2, o[:, 2]), (4, d[:, 0]), (5, d[:, 1]), (6, d[:, 2])):
            col = np.zeros(pad, np.float32)
            col[:n] = src
            rows[:, r] = col.reshape(npk, 16)
        rows[:, 3] = 0.0  # tnear
        rows[:, 7] = 0.0  # time
        rows[:, 8] = np.float32(1e37)  # tfar (embreex's default)
        ints = rows.view(np.uint32)
        ints[:, 9] = _INVALID  # mask
        ints[:, 10] = 0
        ints[:, 11] = 0
        ints[:, 17] = _INVALID  # primID
        ints[:, 18] = _INVALID  # geomID
        ints[:, 19] = _INVALID  # instID
        valid = _aligned((npk, 16), np.int32)
        valid.reshape(-1)[:] = 0
        valid.reshape(-1)[:n] = -1
        L = self._emb.lib
        base, vbase = flat.ctypes.data, valid.ctypes.data
        for k in range(npk):
            L.rtcIntersect16(vbase + 64 * k, self.scene, base + 2048 * k, None)
        t = rows[:, 8].reshape(-1)[:n].astype(np.float64)
        prim = ints[:, 17].reshape(-1)[:n].astype(np.int64)
        geom = ints[:, 18].reshape(-1)[:n].astype(np.int64)
        miss = geom == _INVALID
        geom[miss] = -1
        prim[miss] = -1
        t[miss] = np.inf
        return RayHits(t=t, mesh=geom, triangle=prim)

    def __del__(self):
        try:
            for g in self._geoms:
                self._emb.lib.rtcReleaseGeometry(g)
            self._emb.lib.rtcReleaseScene(self.scene)
        except Exception:  # pragma: no cover - interpreter shutdown
            pass


def _aligned(shape: tuple[int, ...], dtype, align: int = 64) -> np.ndarray:
    """A C-contiguous array whose data start at a multiple of ``align`` bytes."""
    n = int(np.prod(shape)) * np.dtype(dtype).itemsize
    raw = np.empty(n + align, np.uint8)
    off = (-raw.ctypes.data) % align
    return raw[off:off + n].view(dtype).reshape(shape)
