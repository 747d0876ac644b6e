"""``studio.provenance``: the commit that made a record, on real git checkouts made here."""
from __future__ import annotations

import shutil
import subprocess

import pytest

from studio.provenance import CODE_PATHS, checkout_version, code_version, records_code

pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="needs the git executable")


def _git(root, *args):
    subprocess.run(["git", "-C", str(root), "-c", "user.name=t", "-c", "user.email=t@t", *args],
                   check=True, capture_output=True)


def _checkout(root):
    (root / "studio").mkdir(parents=True)
    (root / "studio" / "a.py").write_text("x = 1\n")
    (root / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    (root / "README.md").write_text("hi\n")
    _git(root, "init", "-q")
    _git(root, "add", ".")
    _git(root, "commit", "-q", "-m", "one")
    head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
    return head.stdout.strip()


def test_a_checkout_names_its_commit_and_only_code_edits_make_it_dirty(tmp_path):
    root = tmp_path / "repo"
    commit = _checkout(root)
    assert checkout_version(root) == {"commit": commit, "dirty": False}
    (root / "README.md").write_text("edited\n")  # not code: the numbers are still the commit's
    (root / "notes.txt").write_text("untracked\n")
    assert checkout_version(root) == {"commit": commit, "dirty": False}
    (root / "studio" / "a.py").write_text("x = 2\n")
    assert checkout_version(root) == {"commit": commit, "dirty": True}
    assert "studio" in CODE_PATHS and "pipeline" in CODE_PATHS


def test_no_checkout_or_an_enclosing_one_is_unknown(tmp_path):
    # a folder that is not this project's tree, or one that is but not a checkout's top level (an
    # install inside another repository): never the enclosing repository's commit
    assert checkout_version(tmp_path) == {"commit": None, "dirty": None}
    bare = tmp_path / "bare"
    (bare / "studio").mkdir(parents=True)
    (bare / "pyproject.toml").write_text("")
    assert checkout_version(bare) == {"commit": None, "dirty": None}
    outer = tmp_path / "outer"
    _checkout(outer)
    inner = outer / "site-packages"
    (inner / "studio").mkdir(parents=True)
    (inner / "pyproject.toml").write_text("")
    assert checkout_version(inner) == {"commit": None, "dirty": None}


def test_this_process_knows_its_own_code():
    v = code_version()
    assert set(v) == {"commit", "dirty"}
    assert v["commit"] is None or (len(v["commit"]) == 40 and isinstance(v["dirty"], bool))
    assert code_version() is v  # once per process


def test_records_are_counted_by_commit():
    a, b = "a" * 40, "b" * 40
    recs = [{"code": {"commit": a, "dirty": False}}, {"code": {"commit": a, "dirty": False}},
            {"code": {"commit": b, "dirty": True}}, {}, {"code": {"commit": None, "dirty": None}}]
    assert records_code(recs) == {a: 2, b + "+dirty": 1, "unrecorded": 2}
    assert records_code([]) == {}
