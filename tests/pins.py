"""Pinned numbers per CPU: the accuracy tests' exact regression values, one set per kind of machine.

The fits (L-BFGS over the flow's samples and the refinement), the loop's discrete choices (the view,
the touch targets) and hence every error row depend on float rounding, and the rounding depends on
the CPU: torch's kernels dispatch by instruction set (``torch.backends.cpu.get_cpu_capability()``)
and MKL's by vendor. Measured: the same commit (2492c84's demo, seed 0, one thread) gives the
standing demo's start-view error 62.7 mm on the AMD EPYC machines of sessions 7-14, 54.9 mm on the
Intel Xeon (AVX-512) of session 15, and 35.8 / 51.7 mm there with torch and MKL forced to AVX2 /
their generic paths: no setting reproduces another vendor's numbers, so a pin holds on one kind of
machine only.

A table maps a machine key prefix to the values measured there::

    ROBOT = {"AuthenticAMD": (...), "GenuineIntel/AVX512": (...)}

:func:`expected` picks the longest key that is this machine's key (``machine()``, e.g.
``"GenuineIntel/AVX512"``) or a prefix of it at a ``/``. Where a table holds no entry for this
machine, the test calls :func:`unpinned`, which warns with the values obtained (so that a session on a new kind of machine
can pin them, with the commit that produced them) and checks nothing exact: each test's own
invariants (the chosen view lowers the error, the fused rows beat camera-only, ...) still run
everywhere.

Re-pinning after a change of method: ``HMR_PINS=report pytest -W always <the pinned tests>`` makes every
table look empty, so each pinned test warns with all the values it obtains in one run (instead of
stopping at its first mismatch) and still checks its invariants; copy the values into the tables.
"""
from __future__ import annotations

import functools
import os
import platform
import warnings

import pytest


@functools.lru_cache(maxsize=1)
def machine() -> str:
    """``"<CPU vendor>/<torch CPU capability>"``, e.g. ``"GenuineIntel/AVX512"``, ``"AuthenticAMD/AVX2"``."""
    vendor = ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("vendor_id"):
                    vendor = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    vendor = vendor or platform.processor() or platform.machine() or "unknown"
    import torch

    return f"{vendor}/{torch.backends.cpu.get_cpu_capability()}"


def expected(table: dict):
    """The value of ``table`` for this machine (longest matching key prefix), or None (always None
    with ``HMR_PINS=report``: see the module's docstring)."""
    if os.environ.get("HMR_PINS") == "report":
        return None
    key = machine()
    hits = [k for k in table if key == k or key.startswith(k + "/")]
    return table[max(hits, key=len)] if hits else None


def unpinned(what: str, obtained, stacklevel: int = 2) -> None:
    """Warn that this machine has no pins for ``what``, with the values ``obtained``."""
    warnings.warn(f"no pinned numbers for machine {machine()!r} ({what}): obtained {obtained!r}; "
                  "pin them in the test's table under this key", stacklevel=stacklevel)


def check(what: str, obtained, pin, band: dict) -> None:
    """A sequence of numbers against this machine's pin (``expected(table)``): ``obtained ==
    approx(pin, **band)``, or :func:`unpinned` where the pin is None."""
    if pin is None:
        unpinned(what, list(obtained), stacklevel=3)
    else:
        assert list(obtained) == pytest.approx(list(pin), **band), what
