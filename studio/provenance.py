"""Which code made a record: the git commit of the checkout this package runs from.

A suite folder grows across sessions and machines (a killed run resumes, ``--cases 400`` grows a
run), so one folder can hold records made by several commits. Each case record carries
``code`` = :func:`code_version` and ``results.json`` counts the commits of the records it
aggregates (``code.records``), so a reader can see which code made which numbers without a
hand-kept table.
"""

from __future__ import annotations

import functools
import pathlib
import subprocess

# the paths whose edits change what a suite computes (a changed README does not)
CODE_PATHS = ("studio", "pipeline", "blend_assets", "pyproject.toml")


@functools.lru_cache(maxsize=1)
def code_version() -> dict:
    """``{"commit": 40-hex str | None, "dirty": bool | None}`` of the source tree this module is in.

    ``commit`` is None where the package does not run from a git checkout of this project (a wheel
    in site-packages, a Ray worker on another machine, no ``git``): a folder enclosing the install
    is never mistaken for it, since the checkout's top level must be this package's root.
    ``dirty`` is True where tracked files under :data:`CODE_PATHS` differ from the commit (the
    numbers are then not exactly the commit's). Computed once per process (three ``git`` calls)."""
    return checkout_version(pathlib.Path(__file__).resolve().parents[1])


def checkout_version(root: pathlib.Path) -> dict:
    """:func:`code_version` of the source tree at ``root`` (a folder holding ``pyproject.toml`` and
    ``studio/``), uncached."""
    root = pathlib.Path(root).resolve()
    unknown = {"commit": None, "dirty": None}
    if not (root / "pyproject.toml").is_file() or not (root / "studio").is_dir():
        return unknown

    def git(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=20)

    try:
        top = git("rev-parse", "--show-toplevel")
        if top.returncode != 0 or pathlib.Path(top.stdout.strip()).resolve() != root:
            return unknown
        head = git("rev-parse", "HEAD")
        if head.returncode != 0:
            return unknown
        status = git("status", "--porcelain", "--untracked-files=no", "--", *CODE_PATHS)
    except (OSError, subprocess.SubprocessError):
        return unknown
    dirty = bool(status.stdout.strip()) if status.returncode == 0 else None
    return {"commit": head.stdout.strip(), "dirty": dirty}


def records_code(records) -> dict:
    """How many of ``records`` (case dicts) each code made: ``{"<commit>[+dirty]": count}``, with
    "unrecorded" for records made before records carried their code (or without a checkout)."""
    out: dict[str, int] = {}
    for r in records:
        code = r.get("code") or {}
        commit = code.get("commit")
        key = "unrecorded" if commit is None else commit + ("+dirty" if code.get("dirty") else "")
        out[key] = out.get(key, 0) + 1
    return dict(sorted(out.items()))
