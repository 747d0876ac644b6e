"""pipeline/ must run on a real robot: every module imports with bpy and mathutils unavailable."""
from __future__ import annotations

import pathlib
import subprocess
import sys

import pipeline

CODE = r"""
import importlib, pkgutil, sys

class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("bpy", "mathutils", "bpy_extras", "studio"):
            raise ImportError(f"{name} is hidden in this test")
        return None

sys.meta_path.insert(0, Block())
import pipeline
names = sorted(m.name for m in pkgutil.walk_packages(pipeline.__path__, "pipeline."))
for n in names:
    importlib.import_module(n)
assert not any(k.split(".")[0] in ("bpy", "mathutils") for k in sys.modules)
print(len(names))
"""


def test_every_pipeline_module_imports_without_bpy():
    root = pathlib.Path(pipeline.__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, cwd=root, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    n = int(proc.stdout.strip().splitlines()[-1])
    assert n >= 30  # every module was walked (robot subpackage included)
