"""pipeline.files: atomic writes that name the path and leave no temporary file, and the output-folder
guard every writing command goes through (identity marker first, foreign folders refused, one lock)."""
from __future__ import annotations

import errno
import json
import os
import pathlib
import subprocess
import sys
import textwrap
import time

import pytest

from pipeline import files
from pipeline.files import OutputDirBusy, OutputDirError, claim_output_dir


def _tree(root: pathlib.Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _fail_fsync(monkeypatch, after: int = 0, code: int = errno.ENOSPC):
    """os.fsync of files raises ``code`` after ``after`` successful calls (a full disk)."""
    real = os.fsync
    calls = {"n": 0}

    def fsync(fd):
        calls["n"] += 1
        if calls["n"] > after:
            raise OSError(code, os.strerror(code))
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    return calls


# ---------------------------------------------------------------------------------------------- atomic writes

def test_atomic_write_failure_names_the_path_and_leaves_nothing(tmp_path, monkeypatch):
    target = tmp_path / "gt.json"
    target.write_bytes(b"old")
    _fail_fsync(monkeypatch)
    with pytest.raises(OSError) as e:
        files.atomic_write_bytes(target, b"new")
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(target)
    assert "cannot write" in files.os_error_line(e.value) and "ENOSPC" in files.os_error_line(e.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gt.json"] and target.read_bytes() == b"old"
    with pytest.raises(OSError) as e:
        files.atomic_write_dir(tmp_path / "view", {"a.png": b"1", "b.npy": b"2"})
    assert e.value.errno == errno.ENOSPC and str(tmp_path / "view") in str(e.value.filename)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gt.json"]


def test_atomic_write_dir_uses_unique_temporary_names(tmp_path):
    views = tmp_path / "views"
    views.mkdir()
    # a user's folders named like the old fixed temporary names are never touched
    for name in (".front.partial", "front.partial"):
        (views / name).mkdir()
        (views / name / "keep.txt").write_text("mine")
    files.atomic_write_dir(views / "front", {"rgb.png": b"x"})
    assert (views / "front" / "rgb.png").read_bytes() == b"x"
    assert (views / ".front.partial" / "keep.txt").read_text() == "mine"
    assert (views / "front.partial" / "keep.txt").read_text() == "mine"
    assert oct((views / "front").stat().st_mode & 0o777) == oct(0o777 & ~files._umask())  # like mkdir
    assert files.partial_target(".front.partial-abc12345") == "front"
    assert files.partial_target(".gt.json.abcd1234.tmp") == "gt.json"
    assert files.partial_target("front") is None and files.partial_target(".hidden") is None


# ---------------------------------------------------------------------------------------------- the guard

@pytest.mark.parametrize("bad, needle", [("", "must name a folder"), ("file", "is not a directory"),
                                         ("dangling", "symbolic link to nothing")])
def test_refused_paths(tmp_path, bad, needle):
    (tmp_path / "file").write_text("user data")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    before = sorted(os.listdir(tmp_path))
    path = str(tmp_path / bad) if bad else ""
    with pytest.raises(OutputDirError) as e:
        claim_output_dir(path, "render")
    assert needle in str(e.value) and "\n" not in str(e.value)
    assert sorted(os.listdir(tmp_path)) == before and not (tmp_path / "nowhere").exists()
    assert (tmp_path / "file").read_text() == "user data"


def test_fresh_folder_gets_the_marker_first(tmp_path, monkeypatch):
    written = []
    real = files.atomic_write_bytes
    monkeypatch.setattr(files, "atomic_write_bytes", lambda p, d, fsync=True: (written.append(pathlib.Path(p).name),
                                                                                real(p, d, fsync))[1])
    out = tmp_path / "a" / "b"
    with claim_output_dir(out, "render", "digest-1") as claim:
        assert claim.created and not claim.resumed and written == [files.MARKER]
        assert json.loads((out / files.MARKER).read_text())["kind"] == "render"
        assert (out / files.LOCK).read_text().strip() == str(os.getpid())
    assert not (out / files.LOCK).exists()  # released: the lock file goes with the lock
    # the same kind and identity resumes; another identity or kind is refused, touching nothing
    with claim_output_dir(out, "render", "digest-1") as claim:
        assert claim.resumed and not claim.created
    before = _tree(out)
    with pytest.raises(OutputDirError, match="another render"):
        claim_output_dir(out, "render", "digest-2")
    with pytest.raises(OutputDirError, match="'hmr-studio render', not of 'hmr-studio demo'"):
        claim_output_dir(out, "demo")
    assert _tree(out) == before


def test_foreign_folder_is_refused_untouched(tmp_path):
    out = tmp_path / "mine"
    (out / "views" / "front").mkdir(parents=True)
    (out / "views" / "front" / "canary.txt").write_text("do not touch")
    (out / "gt.json").write_text("{}")
    before, names = _tree(out), sorted(p.name for p in out.rglob("*"))
    for kind in ("render", "demo", "evaluate"):
        with pytest.raises(OutputDirError) as e:
            claim_output_dir(out, kind)
        assert "is not an hmr-studio" in str(e.value) and "nothing was written" in str(e.value)
    with pytest.raises(OutputDirError):
        files.check_output_dir(out, "render")
    assert _tree(out) == before and sorted(p.name for p in out.rglob("*")) == names
    # an empty folder (or one holding only a stale lock of a killed claim) is accepted
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / files.LOCK).write_text("12345\n")
    with claim_output_dir(empty, "demo") as claim:
        assert not claim.created and (empty / files.MARKER).is_file()


def test_custom_marker_and_check(tmp_path):
    out = tmp_path / "run"

    def check(p):
        if json.loads(p.read_text())["seed"] != 0:
            raise ValueError("other seed")

    with claim_output_dir(out, "evaluate", marker="run.json", check=check, content=b'{"seed": 0}\n'):
        pass
    assert sorted(os.listdir(out)) == ["run.json"]
    (out / "run.json").write_text('{"seed": 3}\n')
    with pytest.raises(ValueError, match="other seed"):
        claim_output_dir(out, "evaluate", marker="run.json", check=check, content=b'{"seed": 0}\n')
    assert (out / "run.json").read_text() == '{"seed": 3}\n'


def test_a_second_claim_is_refused_with_the_holders_pid(tmp_path):
    out = tmp_path / "out"
    first = claim_output_dir(out, "generate")
    with pytest.raises(OutputDirBusy) as e:
        claim_output_dir(out, "generate")
    assert e.value.pid == os.getpid() and f"pid {os.getpid()}" in str(e.value) and "in use" in str(e.value)
    first.release()
    with claim_output_dir(out, "generate"):
        pass


def test_lock_held_by_another_process(tmp_path):
    out = tmp_path / "out"
    code = textwrap.dedent(f"""
        import sys, time
        from pipeline.files import claim_output_dir
        c = claim_output_dir({str(out)!r}, "render")
        print("held", flush=True)
        sys.stdin.readline()
        c.release()
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                            cwd=pathlib.Path(files.__file__).parents[1])
    try:
        assert proc.stdout.readline().strip() == "held"
        with pytest.raises(OutputDirBusy) as e:
            claim_output_dir(out, "render")
        assert e.value.pid == proc.pid
    finally:
        proc.communicate("\n", timeout=30)
    with claim_output_dir(out, "render"):  # released by the other process
        pass
    # a holder that is killed releases the lock with its death (the stale file is reused)
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                            cwd=pathlib.Path(files.__file__).parents[1])
    assert proc.stdout.readline().strip() == "held"
    proc.kill()
    proc.wait(timeout=30)
    assert (out / files.LOCK).exists()
    with claim_output_dir(out, "render"):
        pass


def test_shared_claims_for_shards(tmp_path):
    out = tmp_path / "ds"
    a = claim_output_dir(out, "generate", shared=True, sublock="shard-0-of-2")
    b = claim_output_dir(out, "generate", shared=True, sublock="shard-1-of-2")
    with pytest.raises(OutputDirBusy):
        claim_output_dir(out, "generate", shared=True, sublock="shard-1-of-2")  # the same shard twice
    with pytest.raises(OutputDirBusy):
        claim_output_dir(out, "generate")  # an exclusive run (a merge) waits for every shard
    assert not a.exclusive
    a.release()
    assert (out / files.LOCK).exists()  # b still holds it
    b.release()
    assert not any(p.name.startswith(files.LOCK) for p in out.iterdir())
    with claim_output_dir(out, "generate") as c:
        assert c.exclusive


def test_remove_partials_only_removes_the_writers_own_names(tmp_path):
    out = tmp_path / "out"
    with claim_output_dir(out, "render") as claim:
        views = out / "views"
        views.mkdir()
        for name in (".front.partial-abcd1234", ".front.partial", ".other.partial-abcd1234"):
            (views / name).mkdir()
        (views / "front.partial").mkdir()           # a name a user may choose: not a temporary name
        (views / ".notes").write_text("hidden user file")
        (out / ".gt.json.abcd1234.tmp").write_text("half")
        (tmp_path / "outside").mkdir()
        (views / ".link.partial-x").symlink_to(tmp_path / "outside")
        n = claim.remove_partials(views, lambda t: t in ("front", "link"))
        assert n == 3
        assert sorted(p.name for p in views.iterdir()) == [".notes", ".other.partial-abcd1234", "front.partial"]
        assert (tmp_path / "outside").is_dir()  # a link is removed, never followed
        assert claim.remove_partials(out, lambda t: t == "gt.json") == 1
        with pytest.raises(ValueError, match="not inside"):
            claim.remove_partials(tmp_path, lambda t: True)


def test_failed_run_in_a_new_folder_leaves_no_empty_folder(tmp_path):
    out = tmp_path / "new"
    with pytest.raises(RuntimeError):
        with claim_output_dir(out, "demo"):
            raise RuntimeError("the run failed before writing")
    assert not out.exists()
    kept = tmp_path / "kept"
    with pytest.raises(RuntimeError):
        with claim_output_dir(kept, "demo"):
            (kept / "metrics.json").write_text("{}")
            raise RuntimeError("failed after writing")
    assert sorted(os.listdir(kept)) == [files.MARKER, "metrics.json"]


def test_read_only_file_system_is_an_os_error_naming_the_path(tmp_path, monkeypatch):
    real = pathlib.Path.mkdir

    def mkdir(self, *a, **k):
        if str(self).startswith(str(tmp_path / "ro")):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(self))
        return real(self, *a, **k)

    monkeypatch.setattr(pathlib.Path, "mkdir", mkdir)
    with pytest.raises(OSError) as e:
        claim_output_dir(tmp_path / "ro" / "out", "render")
    assert e.value.errno == errno.EROFS and str(tmp_path / "ro") in e.value.filename
    assert "Read-only file system" in files.os_error_line(e.value)


def test_full_disk_while_writing_the_marker(tmp_path, monkeypatch):
    _fail_fsync(monkeypatch)
    out = tmp_path / "full"
    with pytest.raises(OSError):
        claim_output_dir(out, "render")
    assert not out.exists()  # the folder it made is removed again, lock file and all


def test_claim_is_fast(tmp_path):
    t = time.perf_counter()
    for i in range(50):
        with claim_output_dir(tmp_path / f"o{i}", "render", "x"):
            pass
    assert time.perf_counter() - t < 5.0
