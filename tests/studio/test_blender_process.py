"""A spawned worker of a parent that imported bpy can still import bpy."""
from __future__ import annotations

import multiprocessing
import sys

from studio.blender_process import _BLENDER_SCRIPT_DIR, bpy_importable


def test_spawned_child_of_a_bpy_parent_imports_bpy():
    import bpy  # noqa: F401  (the parent imports Blender, as a test session or a driver does)

    assert any(_BLENDER_SCRIPT_DIR.search(p) for p in sys.path)  # what a spawned child inherits
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        assert pool.apply_async(bpy_importable).get(timeout=240) is True
