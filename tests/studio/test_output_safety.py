"""Issue 13: no command loses a user's file, hangs on a small input or exits 0 on failure.

The real command line (subprocesses) for refusals, which happen before Blender starts; real
Blender (Workbench, small images) where a render is involved: a full disk during a render (a
monkeypatched fsync, and a real 1 MiB tmpfs where this machine lets the tests mount one), a
resume after it, and a second run on a folder another run holds."""
from __future__ import annotations

import errno
import fcntl
import hashlib
import os
import pathlib
import resource
import subprocess
import sys

import pytest

from pipeline import files

REPO = pathlib.Path(__file__).resolve().parents[2]

SMALL = """
name: small
human: {pose: standing/neutral, phenotype: neutral, support: floor}
camera: {image_size: [160, 120]}
views:
  - {name: front, azimuth_deg: 0, height_m: 1.1, distance_m: 0.7}
render: {engine: workbench}
"""


def _limit_memory():  # a runaway loader would hit this instead of the machine
    resource.setrlimit(resource.RLIMIT_AS, (6 << 30, 6 << 30))


def _run(args, cwd, timeout=300):
    return subprocess.run([sys.executable, "-m", "studio.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout, env={**os.environ, "PYTHONPATH": str(REPO)},
                          preexec_fn=_limit_memory)


def _one_line(proc) -> str:
    """The one line on stderr (a subprocess's, or capsys's for an in-process run)."""
    err = proc.stderr if hasattr(proc, "stderr") else proc.err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err[-3000:]
    assert lines[0].startswith("hmr-studio: error: "), lines[0]
    return lines[0]


def _tree(root: pathlib.Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() or p.is_symlink()}


def _user_folder(root: pathlib.Path) -> pathlib.Path:
    """A user's own folder that looks like an output folder: canaries everywhere a command writes."""
    (root / "views" / "front").mkdir(parents=True)
    (root / "views" / "front" / "canary.txt").write_text("the user's file")
    for name in ("gt.json", "robot.json", "metrics.json", "report.md", "results.json", "labels.npz"):
        (root / name).write_text(f"the user's {name}")
    return root


# ---------------------------------------------------------------------------------------------- class 1

def test_no_command_writes_into_a_folder_that_is_not_its_own(tmp_path):
    user = _user_folder(tmp_path / "user")
    before = _tree(user)
    for args in (["render", "--scene", "standing", "--out", user],
                 ["demo", "--out", user],
                 ["evaluate", "occlusion", "--quick", "--out", user],
                 ["generate", "--out", user, "--num", "1"]):
        proc = _run(args, tmp_path)
        assert proc.returncode == 2, (args, proc.stderr[-2000:])
        line = _one_line(proc)
        assert str(user) in line and "nothing was written" in line, line
        assert _tree(user) == before, args


@pytest.mark.parametrize("kind", ["empty", "dangling", "file"])
def test_bad_out_paths(kind, tmp_path):
    (tmp_path / "a_file").write_text("user data")
    (tmp_path / "link").symlink_to(tmp_path / "target")
    out = {"empty": "", "dangling": tmp_path / "link", "file": tmp_path / "a_file"}[kind]
    before = sorted(os.listdir(tmp_path))
    for cmd in (["render", "--scene", "standing"], ["demo"], ["generate", "--num", "1"]):
        proc = _run([*cmd, "--out", out], tmp_path)
        assert proc.returncode == 2, proc.stderr
        line = _one_line(proc)
        assert "--out" in line
    assert sorted(os.listdir(tmp_path)) == before and not (tmp_path / "target").exists()
    assert (tmp_path / "a_file").read_text() == "user data"


def test_a_view_named_like_a_temporary_folder_is_refused(tmp_path):
    proc = _run(["render", "--scene", "standing", "--view", "az=10,name=.front_left.partial", "--out",
                 tmp_path / "o"], tmp_path)
    assert proc.returncode == 2
    line = _one_line(proc)
    assert "--view" in line and "must not start with '.'" in line
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------------------------- class 2

LAUGHS = "\n".join(
    ['a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    + [f"{c}: &{c} [{', '.join([f'*{p}'] * 9)}]" for p, c in zip("abcdefgh", "bcdefghi")]
) + "\nname: *i\n"


def test_billion_laughs_is_refused_by_every_command(tmp_path):
    f = tmp_path / "laughs.yaml"
    f.write_text(LAUGHS)
    assert f.stat().st_size < 1000
    for args in (["validate", "--scene", f], ["render", "--scene", f, "--out", tmp_path / "o"],
                 ["generate", "--config", f, "--num", "1", "--out", tmp_path / "g"]):
        proc = _run(args, tmp_path, timeout=120)
        assert proc.returncode == 2, proc.stderr[-2000:]
        line = _one_line(proc)
        assert str(f) in line and "refused" in line and len(line) < 300
    assert not (tmp_path / "o").exists() and not (tmp_path / "g").exists()


# ---------------------------------------------------------------------------------------------- class 3

@pytest.mark.parametrize("old, new, needles", [
    ("distance_m: 0.7}", "distance_m: 1e9}", ["views[0].distance_m", "1000000000.0"]),
    ("[160, 120]", "[200000, 150000]", ["camera.image_size[0]", "200000"]),
    ("name: front,", 'name: "fr\\x07ont",', ["views[0].name", "control characters"]),
    ("name: front,", "name: " + "v" * 300 + ",", ["views[0].name", "at most 100 bytes"]),
])
def test_validate_catches_what_render_cannot_make(old, new, needles, tmp_path):
    scene = tmp_path / "scene.yaml"
    scene.write_text(SMALL.replace(old, new))
    for args in (["validate", "--scene", scene], ["render", "--scene", scene, "--out", tmp_path / "o"]):
        proc = _run(args, tmp_path)
        assert proc.returncode == 2, proc.stderr[-2000:]
        line = _one_line(proc)
        assert str(scene) in line
        for n in needles:
            assert n in line, line
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------------------------- class 4

def test_not_utf8_scene_and_bad_view_look_at_are_one_line(tmp_path):
    scene = tmp_path / "latin1.yaml"
    scene.write_bytes(SMALL.replace("name: small", "name: caf\xe9").encode("latin-1"))
    proc = _run(["validate", "--scene", scene], tmp_path)
    assert proc.returncode == 2 and "not UTF-8 text" in _one_line(proc) and str(scene) in _one_line(proc)
    proc = _run(["render", "--scene", "standing", "--view", "az=30,look_at=Nose", "--out", tmp_path / "o"], tmp_path)
    assert proc.returncode == 2
    line = _one_line(proc)
    assert line.startswith("hmr-studio: error: --view") and "'Nose'" in line and "standing.yaml" not in line
    proc = _run(["render", "--scene", "standing", "--seed", "abc", "--out", tmp_path / "o"], tmp_path)
    assert proc.returncode == 2 and "--seed" in _one_line(proc)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("flag, value", [("--start-height", "9"), ("--touches", "1000"), ("--num-samples", "10000000"),
                                         ("--start-height", "nan")])
def test_invalid_demo_flag_is_its_own_line_and_creates_nothing(flag, value, tmp_path):
    out = tmp_path / "demo"
    proc = _run(["demo", flag, value, "--out", out], tmp_path)
    assert proc.returncode == 2
    line = _one_line(proc)
    assert line.startswith(f"hmr-studio: error: {flag}: ") and value in line, line
    assert not out.exists()


def test_unreachable_demo_start_is_blamed_on_start_height(tmp_path):
    out = tmp_path / "demo"
    proc = _run(["demo", "--start-height", "2.0", "--out", out], tmp_path)
    assert proc.returncode == 2
    line = _one_line(proc)
    assert line.startswith("hmr-studio: error: --start-height: views[start0]: the robot cannot take this view"), line
    assert not out.exists()


def test_scientific_notation_in_a_scene_file(tmp_path):
    scene = tmp_path / "sci.yaml"
    scene.write_text(SMALL + "lidar: {noise_sigma_m: 2e-2}\ntouch: {standoff_m: 1e-1}\n")
    proc = _run(["validate", "--scene", scene], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]


# ---------------------------------------------------------------------------------------------- real renders

def _fail_fsync_after(monkeypatch, n: int):
    real = os.fsync
    calls = {"n": 0}

    def fsync(fd):
        calls["n"] += 1
        if calls["n"] > n:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)


def _hidden(root: pathlib.Path) -> list[str]:
    """Temporary names anywhere under root (the marker and lock are the guard's own)."""
    return sorted(str(p.relative_to(root)) for p in root.rglob(".*") if p.name not in (files.MARKER,))


def test_full_disk_during_render_is_one_line_and_resumes(tmp_path, monkeypatch, capsys):
    from studio import cli

    scene = tmp_path / "scene.yaml"
    scene.write_text(SMALL)
    out = tmp_path / "out"
    args = ["render", "--scene", str(scene), "--out", str(out)]
    _fail_fsync_after(monkeypatch, 4)  # the marker, scene.yaml, gt.json, human.ply; then the view
    assert cli.main(args) == 1
    line = _one_line(capsys.readouterr())
    assert line == f"hmr-studio: error: render: cannot write {out / 'views' / 'front'}: No space left on device (ENOSPC)"
    assert _hidden(out) == [] and not (out / "views" / "front").exists()  # no partial folder, no temporary file
    assert {"scene.yaml", "gt.json", "human.ply"} <= set(os.listdir(out))
    monkeypatch.undo()
    (out / "notes.txt").write_text("a user's note in the output folder")
    assert cli.main(args) == 0
    assert sorted(os.listdir(out / "views" / "front")) == sorted(
        ["rgb.png", "depth.npy", "instance.png", "parts.png", "vertex_visibility.npy", "labels.json"])
    assert (out / "notes.txt").read_text() == "a user's note in the output folder" and _hidden(out) == []


def _mount_tmpfs(mnt: pathlib.Path, options: str):
    """Mount a real tmpfs at ``mnt`` where this machine lets the tests (root, CAP_SYS_ADMIN), else skip."""
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    try:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(mnt)], capture_output=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as e:
        pytest.skip(f"cannot mount a tmpfs here: {e}")
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode(errors='replace').strip()}")


@pytest.fixture
def tiny_tmpfs(tmp_path):
    """A real 1 MiB file system (tmpfs), where this machine lets the tests mount one."""
    mnt = tmp_path / "tiny"
    _mount_tmpfs(mnt, "size=1m")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


@pytest.fixture
def read_only_tmpfs(tmp_path):
    mnt = tmp_path / "ro_fs"
    _mount_tmpfs(mnt, "ro,size=1m")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_really_read_only_out(read_only_tmpfs, tmp_path):
    for args in (["generate", "--num", "1"], ["evaluate", "occlusion", "--quick"]):
        proc = _run([*args, "--out", read_only_tmpfs / "out"], tmp_path)
        assert proc.returncode == 1, proc.stderr[-2000:]
        assert _one_line(proc) == (f"hmr-studio: error: {args[0]}: cannot write {read_only_tmpfs / 'out'}: "
                                   f"Read-only file system (EROFS)")


def test_really_full_disk_during_render(tiny_tmpfs, tmp_path, capsys):
    from studio import cli

    scene = tmp_path / "scene.yaml"
    scene.write_text(SMALL.replace("[160, 120]", "[640, 480]"))  # depth.npy alone is 1.2 MB
    out = tiny_tmpfs / "out"
    assert cli.main(["render", "--scene", str(scene), "--out", str(out)]) == 1
    line = _one_line(capsys.readouterr())
    assert line.startswith("hmr-studio: error: render: cannot write ") and "(ENOSPC)" in line and str(out) in line
    assert _hidden(out) == [] and not (out / "views" / "front").exists()


def test_a_second_run_on_a_held_folder_refuses(tmp_path):
    scene = tmp_path / "scene.yaml"
    scene.write_text(SMALL)
    out = tmp_path / "out"
    out.mkdir()
    fd = os.open(out / files.LOCK, os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # what a running render holds
        os.write(fd, f"{os.getpid()}\n".encode())
        proc = _run(["render", "--scene", scene, "--out", out], tmp_path)
    finally:
        os.close(fd)
    assert proc.returncode == 2
    line = _one_line(proc)
    assert "is in use by another hmr-studio run" in line and f"pid {os.getpid()}" in line and str(out) in line
    assert sorted(os.listdir(out)) == [files.LOCK]  # the refused run wrote nothing


def test_read_only_out_is_one_line(tmp_path, monkeypatch, capsys):
    from studio import cli

    real = pathlib.Path.mkdir

    def mkdir(self, *a, **k):
        if str(self).startswith(str(tmp_path / "ro")):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(self))
        return real(self, *a, **k)

    monkeypatch.setattr(pathlib.Path, "mkdir", mkdir)
    assert cli.main(["generate", "--out", str(tmp_path / "ro" / "ds"), "--num", "1"]) == 1
    line = _one_line(capsys.readouterr())
    assert line == f"hmr-studio: error: generate: cannot write {tmp_path / 'ro' / 'ds'}: Read-only file system (EROFS)"


def test_canary_survives_a_real_render_next_to_it(tmp_path):
    """A user's folder holding other things: a render into a new sub-folder leaves them alone."""
    user = _user_folder(tmp_path / "user")
    before = _tree(user)
    scene = tmp_path / "scene.yaml"
    scene.write_text(SMALL)
    proc = _run(["render", "--scene", scene, "--out", user / "render"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    after = _tree(user)
    assert {k: v for k, v in after.items() if not k.startswith("render/")} == before
    assert (user / "render" / "views" / "front" / "rgb.png").is_file()
