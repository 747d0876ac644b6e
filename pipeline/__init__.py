"""hmr-studio's headless pipeline: torch and numpy, never ``bpy`` (it also runs against a real robot).

Floors, lowest first; a module imports only from its own floor or lower ones (checked by
``tests/pipeline/test_layers.py``; the map is docs/architecture.md):

=============  ==============================================================================
floor          holds
=============  ==============================================================================
(root)         ``camera``, ``rotations``, ``paths``, ``parsing`` (strict YAML, typed specs),
               ``files`` (atomic writes, the cache folder)
``body``       skeleton, the Anny body model, joint limits, pose library, samplers, appearance,
               the down-sampled surface
``visibility`` the Embree ray caster, ground-truth passes, the z-buffer
``robot``      URDF, kinematics, geometry, collision, IK
``sensing``    the world boundary (``World``, ``Observation``), measurements, detections,
               detectors, the leg detector
``scene``      scene specs, resolution, placement, robot views, the simulated world and sensors
``estimation`` the camera estimator, priors, pose distributions, uncertainty, fusion
``loop``       the closed loop, active measurement, the episode set-up, the registries
``evaluation`` suites, metrics, tables, figures, reports
=============  ==============================================================================

Each subpackage's ``__init__`` is a small facade of its public names, imported on first use
(:func:`lazy_exports`), so ``import pipeline.body`` stays cheap.
"""
from __future__ import annotations

import importlib
import sys

FLOORS: tuple[str, ...] = ("body", "visibility", "robot", "sensing", "scene", "estimation", "loop", "evaluation")


def lazy_exports(package: str, exports: dict[str, str]):
    """A PEP 562 facade for ``package``: ``exports`` maps each public name to the submodule that
    defines it. Returns ``(__getattr__, __dir__, __all__)`` for the package's ``__init__``; a
    submodule is imported when one of its names is first used."""
    def __getattr__(name: str):
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{module}"), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(exports))

    return __getattr__, __dir__, sorted(exports)


def exports_of(table: dict[str, str]) -> dict[str, str]:
    """``{"module": "Name Name ..."}`` -> ``{"Name": "module"}`` (the facades' tables)."""
    return {name: module for module, names in table.items() for name in names.split()}
