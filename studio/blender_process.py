"""Set-up for fresh worker processes that will import ``bpy``, and the background renderer's child.

A process started with the *spawn* method inherits its parent's ``sys.path``. If the parent had
imported ``bpy`` (a test session, a notebook, a driver that rendered something), that path holds
Blender's script folders (``.../bpy/5.0/scripts/modules`` etc.), whose ``bpy`` package shadows the
real one, and the child's ``import bpy`` fails with ``ModuleNotFoundError: No module named
'_bpy'``. :func:`drop_blender_script_paths` removes them; the real ``bpy`` adds them back when it
is imported.
"""
from __future__ import annotations

import re
import sys

_BLENDER_SCRIPT_DIR = re.compile(r"[\\/](bpy|blender)[\\/]\d+\.\d+[\\/]scripts([\\/]|$)")


def drop_blender_script_paths() -> list[str]:
    """Remove Blender's script folders from ``sys.path`` unless ``bpy`` is already imported;
    returns what was removed."""
    if "bpy" in sys.modules:
        return []
    removed = [p for p in sys.path if _BLENDER_SCRIPT_DIR.search(p)]
    sys.path[:] = [p for p in sys.path if not _BLENDER_SCRIPT_DIR.search(p)]
    return removed


def bpy_importable(_=None) -> bool:
    """Whether this process can import the real ``bpy`` (after :func:`drop_blender_script_paths`):
    a check for worker pools."""
    drop_blender_script_paths()
    import bpy

    return hasattr(bpy, "data") and hasattr(bpy, "ops")


def render_server(requests, results) -> None:
    """The child process of ``studio.world.BackgroundRenderer`` (here, in a module that does not
    import bpy, so that the spawned child can drop Blender's script folders before it does): import
    Blender, torch and Anny, take the resolved scene (the first request) and build it, then render
    each ``(i, state, camera)`` request until None; answers ``(i, rgb, seconds)``, ``("ready", None,
    0)`` once built, or ``("error", message, 0)``."""
    try:
        import os

        # the loop has the first claim on the CPU: one software-GL thread (Mesa llvmpipe renders
        # Workbench), a lower priority; the images do not depend on either
        os.environ["LP_NUM_THREADS"] = "1"
        os.nice(5)
        drop_blender_script_paths()
        import time

        import torch

        torch.set_num_threads(1)
        from pipeline.body.model import BodyModel
        from studio.world import BlenderWorld, _render_one

        model = BodyModel()
        resolved = requests.get()
        if resolved is None:  # closed before a scene was set
            return
        world = BlenderWorld(resolved, model)
        results.put(("ready", None, 0.0))
        while True:
            item = requests.get()
            if item is None:
                break
            i, state, camera = item
            t = time.perf_counter()
            rgb = _render_one(world, state, camera)
            results.put((i, rgb, time.perf_counter() - t))
    except BaseException as e:  # noqa: BLE001 (reported to the parent, which then renders itself)
        import traceback

        results.put(("error", f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=4)}", 0.0))
