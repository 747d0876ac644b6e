"""Issue 13, ``generate``: completion is a verified manifest, not a folder name; foreign samples are
refused; failed samples give a non-zero exit; a full disk is one line; one run per folder.

One small real dataset (Workbench, 64 x 48, 3 samples, real worker processes) is made once; a
damaged copy is resumed with real Blender. The other cases replay the reference's real sample files
through a stand-in engine (the driver, which alone writes, is what they test), so they need no render."""
from __future__ import annotations

import errno
import hashlib
import json
import os
import pathlib
import shutil

import pytest

from pipeline import files
from studio import cli
from studio.generate import layout, run
from studio.generate.config import config_digest, load_config
from studio.generate.tasks import SampleResult

NUM = 3
CONFIG = """
name: integrity
scenes: {standing: 1.0}
camera: {image_size: [64, 48]}
sensors: {render: {engine: workbench}}
occluders:
  blanket: {probability: 0.0}
  furniture: {probability: 0.0}
  arm: {probability: 0.0}
"""


@pytest.fixture(scope="module")
def config_file(tmp_path_factory) -> pathlib.Path:
    p = tmp_path_factory.mktemp("cfg") / "gen.yaml"
    p.write_text(CONFIG)
    return p


def _args(out, config_file, *extra):
    return ["generate", "--out", str(out), "--num", str(NUM), "--config", str(config_file), "--no-progress",
            *map(str, extra)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory, config_file) -> pathlib.Path:
    out = tmp_path_factory.mktemp("gen") / "ref"
    assert cli.main(_args(out, config_file)) == 0
    return out


def _tree(root: pathlib.Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _copy(reference: pathlib.Path, dest: pathlib.Path) -> pathlib.Path:
    shutil.copytree(reference, dest)
    return dest


def _err_lines(capsys) -> list[str]:
    return [line for line in capsys.readouterr().err.splitlines() if line.strip()]


class Replay:
    """A stand-in engine: each task's result is the reference sample's real files (as a worker
    returns them: bytes, no manifest)."""

    def __init__(self, reference: pathlib.Path, fail: bool = False):
        self.reference, self.fail, self.asked = reference, fail, []

    def threads_per_worker(self) -> int:
        return 1

    def run(self, tasks, on_result) -> None:
        for t in tasks:
            self.asked.append(t.index)
            if self.fail:
                on_result(SampleResult(t.index, False, failure={"index": t.index, "seed": t.seed, "kind": "error",
                                                                "reason": "stand-in failure", "attempts": []}))
                continue
            d = layout.sample_dir(self.reference, t.index)
            data = {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.name != layout.MANIFEST_FILE}
            on_result(SampleResult(t.index, True, data))


@pytest.fixture
def replay(reference, monkeypatch):
    engine = Replay(reference)
    monkeypatch.setattr(run, "make_engine", lambda opts: engine)
    return engine


# ---------------------------------------------------------------------------------------------- manifests

def test_every_sample_has_a_manifest_that_verifies(reference, config_file):
    cfg = load_config(str(config_file))
    digest = config_digest(cfg, 0)
    for i in range(NUM):
        d = layout.sample_dir(reference, i)
        man = json.loads((d / layout.MANIFEST_FILE).read_text())
        assert man["index"] == i and man["seed"] == 0 and man["config_digest"] == digest
        assert set(man["files"]) == set(layout.SAMPLE_FILES) == {p.name for p in d.iterdir()} - {layout.MANIFEST_FILE}
        for name, rec in man["files"].items():
            data = (d / name).read_bytes()
            assert rec == {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}
        assert layout.sample_complete(reference, i, digest)
    assert not [p for p in reference.rglob(".*")]  # no lock, partial or temporary file left


def test_damaged_samples_are_made_again_with_real_blender(reference, config_file, tmp_path, capsys):
    out = _copy(reference, tmp_path / "damaged")
    (layout.sample_dir(out, 1) / "rgb.png").write_bytes(b"")        # a partial copy: an empty file
    (layout.sample_dir(out, 2) / "depth.npy").unlink()              # ... and a missing one
    assert cli.main(_args(out, config_file)) == 0
    stdout = capsys.readouterr().out
    assert "2 samples to make, 1 already finished, 2 damaged samples made again" in stdout, stdout
    assert _tree(out) == _tree(reference)


def test_resume_remakes_only_what_does_not_verify(reference, config_file, tmp_path, replay, capsys):
    out = _copy(reference, tmp_path / "resume")
    (layout.sample_dir(out, 0) / layout.MANIFEST_FILE).unlink()     # copied without its manifest
    gt = layout.sample_dir(out, 2) / "gt.npz"
    data = bytearray(gt.read_bytes())
    data[100] ^= 0xFF                                               # same size, one byte changed
    gt.write_bytes(bytes(data))
    assert cli.main(_args(out, config_file)) == 0
    assert replay.asked == [0, 2]
    assert _tree(out) == _tree(reference)
    capsys.readouterr()


# ---------------------------------------------------------------------------------------------- merge

def test_merge_leaves_out_a_damaged_sample_and_exits_1(reference, config_file, tmp_path, capsys):
    out = _copy(reference, tmp_path / "merge")
    (layout.sample_dir(out, 1) / "gt.npz").write_bytes(b"")
    assert cli.main(_args(out, config_file, "--merge")) == 1
    lines = _err_lines(capsys)
    assert len(lines) == 1 and "1 damaged sample folders left out" in lines[0], lines
    assert str(layout.sample_dir(out, 1)) in lines[0] and "gt.npz has 0 bytes" in lines[0]
    coco = json.loads((out / "annotations" / "person_keypoints.json").read_text())
    assert [im["id"] for im in coco["images"]] == [1, 3]


def test_merge_refuses_a_sample_of_another_dataset(reference, config_file, tmp_path, capsys):
    out = _copy(reference, tmp_path / "foreign")
    d = layout.sample_dir(out, 2)
    man = json.loads((d / layout.MANIFEST_FILE).read_text())
    other = config_digest(load_config(str(config_file)), 7)
    (d / layout.MANIFEST_FILE).write_text(json.dumps(dict(man, seed=7, config_digest=other)))  # a seed-7 shard's sample
    before = _tree(out)
    for extra in (["--merge"], []):
        assert cli.main(_args(out, config_file, *extra)) == 2
        lines = _err_lines(capsys)
        assert len(lines) == 1 and "belongs to another dataset (seed 7" in lines[0] and str(d) in lines[0], lines
        assert _tree(out) == before  # nothing rebuilt, nothing made


# ---------------------------------------------------------------------------------------------- exit codes

def test_failed_samples_exit_1_with_the_count(config_file, tmp_path, monkeypatch, capsys, reference):
    engine = Replay(reference, fail=True)
    monkeypatch.setattr(run, "make_engine", lambda opts: engine)
    out = tmp_path / "fails"
    for _ in range(2):  # the rerun skips the recorded failures and still says so
        assert cli.main(_args(out, config_file)) == 1
        lines = _err_lines(capsys)
        assert lines[-1] == f"hmr-studio: error: generate: {NUM} of {NUM} samples failed (reasons in {out / 'failures.json'})"
    assert json.loads((out / "failures.json").read_text())["count"] == NUM
    assert engine.asked == list(range(NUM))


def test_infinite_scene_weights_are_refused(tmp_path, capsys):
    cfg = tmp_path / "gen.yaml"
    cfg.write_text("scenes: {standing: 1e308, sitting: 1e308}\n")
    out = tmp_path / "out"
    assert cli.main(["generate", "--out", str(out), "--num", "2", "--config", str(cfg)]) == 2
    lines = _err_lines(capsys)
    assert len(lines) == 1 and "scenes: the weights must have a finite sum" in lines[0]
    assert not out.exists()


# ---------------------------------------------------------------------------------------------- full disk, lock

def test_full_disk_during_generate_is_one_line_and_leaves_no_partial(reference, config_file, tmp_path, replay,
                                                                     monkeypatch, capsys):
    out = tmp_path / "full"
    real = os.fsync
    calls = {"n": 0}

    def fsync(fd):
        calls["n"] += 1
        if calls["n"] > 1 + len(layout.SAMPLE_FILES) + 1 + 3:  # generate.yaml, sample 0, then into sample 1
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    assert cli.main(_args(out, config_file)) == 1
    lines = _err_lines(capsys)
    assert lines == [f"hmr-studio: error: generate: cannot write {layout.sample_dir(out, 1)}: "
                     f"No space left on device (ENOSPC)"], lines
    assert not [p for p in out.rglob(".*")]  # no partial folder, temporary file or lock left
    assert sorted(p.name for p in (out / "samples").iterdir()) == ["00000000"]
    monkeypatch.setattr(os, "fsync", real)
    assert cli.main(_args(out, config_file)) == 0
    assert _tree(out) == _tree(reference)


def test_a_second_run_on_the_same_folder_refuses(reference, config_file, tmp_path, replay, capsys):
    out = tmp_path / "busy"
    cfg = load_config(str(config_file))
    with layout.claim_dataset(out, cfg, 0):
        assert cli.main(_args(out, config_file)) == 2
        lines = _err_lines(capsys)
        assert len(lines) == 1 and "is in use by another hmr-studio run" in lines[0] and f"pid {os.getpid()}" in lines[0]
    assert replay.asked == []
    # shards of one dataset share a folder; a merge waits for them
    with layout.claim_dataset(out, cfg, 0, shard=(0, 2)):
        assert cli.main(_args(out, config_file, "--shard", "1/2")) == 0
        assert replay.asked == [1]
        assert cli.main(_args(out, config_file, "--shard", "0/2")) == 2  # the same shard twice
        assert cli.main(_args(out, config_file, "--merge")) == 2
    capsys.readouterr()
    assert not [p for p in out.iterdir() if p.name.startswith(files.LOCK)]
