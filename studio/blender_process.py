"""Set-up for fresh worker processes that will import ``bpy``.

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
