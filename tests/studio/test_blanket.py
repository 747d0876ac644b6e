"""The blanket: a real Blender cloth drop onto the lying preset (a coarse, short simulation)."""
from __future__ import annotations

import dataclasses

import bpy
import numpy as np
import pytest

from pipeline.body import skeleton
from pipeline.scene.resolve import resolve_scene
from pipeline.scene.spec import BlanketSpec, SpecError, load_scene, parse_scene
from studio import blanket

# coarse and short: the settling, draping and penetration properties already show at this size
SPEC = BlanketSpec(enabled=True, cover="lower_body", resolution=24, frames=30)


def _datablocks() -> dict[str, int]:
    return {k: len(getattr(bpy.data, k)) for k in ("objects", "meshes", "materials", "scenes", "collections")}


@pytest.fixture(scope="module")
def scene(body_model):
    resolved = resolve_scene(load_scene("lying"), body_model)
    human = resolved.meshes[resolved.human_index]
    joints = skeleton.joints_by_name(resolved.body.joints[0])
    colliders = [(m.name, m.vertices, m.faces) for m in resolved.meshes if m.kind == "furniture" or m.name == "floor"]
    return human.vertices, human.faces, joints, colliders


@pytest.fixture(scope="module")
def dropped(scene):
    before = _datablocks()
    result = blanket.simulate_blanket(SPEC, *scene, seed=0)
    return result, before, _datablocks()


def test_grid_and_frame(scene):
    v, _, joints, _ = scene
    frame = blanket.blanket_frame(SPEC, v, joints)
    # lying on the bed along world -Y (head at +Y): the long side runs along the body, toward the feet
    assert frame.along @ np.array([0.0, -1.0, 0.0]) > 0.99
    assert frame.center[2] == pytest.approx(v[:, 2].max() + SPEC.drop_height, abs=0.02)
    grid, quads = blanket.blanket_grid(SPEC, frame, seed=0)
    assert grid.shape == (SPEC.resolution**2, 3) and quads.shape == ((SPEC.resolution - 1) ** 2, 4)
    jitter = grid[:, 2] - frame.center[2]
    assert np.abs(jitter).max() <= SPEC.wrinkle + 1e-12 and jitter.std() > 0.1 * SPEC.wrinkle
    np.testing.assert_array_equal(grid, blanket.blanket_grid(SPEC, frame, seed=0)[0])
    assert not np.array_equal(grid, blanket.blanket_grid(SPEC, frame, seed=1)[0])


def test_settles_and_drapes_over_the_body(dropped, scene):
    result, _, _ = dropped
    body_v = scene[0]
    v = result.vertices
    assert v.shape == (SPEC.resolution**2, 3) and v.dtype == np.float64
    assert result.faces.shape == (2 * (SPEC.resolution - 1) ** 2, 3)
    st = result.stats["after_fix"]
    assert v[:, 2].max() < result.stats["start_z_m"] - 0.02  # it fell
    assert st["lowest_z_m"] < body_v[:, 2].max() - 0.1  # it drapes down past the body's top
    # it rests on the body: over the body's footprint, the median gap is small
    assert st["over_body_count"] > 0.15 * len(v)
    assert st["median_clearance_over_body_m"] < 0.03


def test_does_not_penetrate_the_body(dropped, scene):
    result, _, _ = dropped
    st = result.stats["after_fix"]
    assert st["max_penetration_m"] <= 0.001
    assert st["inside_count"] == 0
    assert st["body_vertices_through"] == 0
    assert result.stats["inside_colliders_after_fix"] == 0
    # the reported figures are the full-mesh check of the returned vertices
    body = blanket.BodySurface(scene[0], scene[1])
    assert not body.inside(result.vertices).any()


def test_leaves_blender_as_it_found_it(dropped):
    _, before, after = dropped
    assert after == before


def test_same_seed_same_blanket_and_cache(dropped, scene, tmp_path, monkeypatch):
    result, _, _ = dropped
    monkeypatch.setenv("HMR_STUDIO_CACHE", str(tmp_path))
    first = blanket.cached_blanket(SPEC, *scene, seed=0)  # simulates again
    assert first.stats["cached"] is False
    np.testing.assert_array_equal(first.vertices, result.vertices)  # bit-identical re-simulation
    files = list((tmp_path / "blankets").glob("*.npz"))
    assert len(files) == 1 and not list((tmp_path / "blankets").glob(".*"))
    second = blanket.cached_blanket(SPEC, *scene, seed=0)
    assert second.stats["cached"] is True
    np.testing.assert_array_equal(second.vertices, first.vertices)
    np.testing.assert_array_equal(second.faces, first.faces)
    assert second.stats["after_fix"] == first.stats["after_fix"]
    # every input is in the key
    key = blanket.cache_key(SPEC, *scene, seed=0)
    assert files[0].stem == key
    assert blanket.cache_key(SPEC, *scene, seed=1) != key
    assert blanket.cache_key(dataclasses.replace(SPEC, frames=31), *scene, seed=0) != key
    v, f, j, c = scene
    assert blanket.cache_key(SPEC, v + 1e-9, f, j, c, seed=0) != key


def test_other_seed_other_blanket(dropped, scene):
    other = blanket.simulate_blanket(SPEC, *scene, seed=1)
    assert np.abs(other.vertices - dropped[0].vertices).max() > 1e-3
    assert other.stats["after_fix"]["max_penetration_m"] <= 0.001


def test_npz_round_trip(dropped, tmp_path):
    result = dropped[0]
    result.to_npz(tmp_path / "b.npz")
    back = blanket.BlanketResult.from_npz(tmp_path / "b.npz")
    np.testing.assert_array_equal(back.vertices, result.vertices)
    np.testing.assert_array_equal(back.faces, result.faces)
    assert back.stats == result.stats


def test_bad_spec_is_rejected_by_the_parser():
    with pytest.raises(SpecError, match=r"x\.yaml: blanket\.resolution: must be >= 4 \(got 2\)"):
        parse_scene({"blanket": {"resolution": 2}}, source="x.yaml")
    with pytest.raises(SpecError, match=r"blanket\.cover"):
        parse_scene({"blanket": {"cover": "head"}}, source="x.yaml")
