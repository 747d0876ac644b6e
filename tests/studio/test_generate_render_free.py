"""``generate --no-rgb`` with shared scenes (``camera.views_per_scene``): the samples of a scene
share its person and furniture and differ in their views; a worker's scene cache never changes a
sample (any order gives the same bytes); the render-free files equal the Blender path's for the
same seed; a killed render-free run resumes to the same dataset.

(The render-free dataset equal, byte for byte, to a Cycles dataset with one scene per sample is
``tests/studio/test_generate.py::test_render_free_gives_the_same_ground_truth``.)
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from studio import cli
from studio.generate import layout

NUM = 6
K = 3
CONFIG = f"""
name: render-free-test
scenes: {{standing: 1.0, sitting: 1.0, lying: 1.0}}
camera: {{image_size: [96, 72], views_per_scene: {K}}}
sensors: {{rgb: false, render: {{engine: workbench}}, touch_contacts: 1}}
occluders:
  blanket: {{probability: 0.0}}
  furniture: {{probability: 0.5}}
  arm: {{probability: 0.3}}
"""


@pytest.fixture(scope="module")
def config_file(tmp_path_factory) -> pathlib.Path:
    p = tmp_path_factory.mktemp("cfg") / "gen.yaml"
    p.write_text(CONFIG)
    return p


def _config(config_file, **sensors):
    from studio.generate.config import load_config

    cfg = load_config(str(config_file))
    return dataclasses.replace(cfg, sensors=dataclasses.replace(cfg.sensors, **sensors)) if sensors else cfg


def _make(cfg, indices) -> dict[int, dict[str, bytes]]:
    """Each sample's files, made in this process in the order given, from an empty scene cache."""
    from studio.generate import worker
    from studio.generate.tasks import SampleTask

    worker._SCENES.clear()
    out = {}
    for i in indices:
        res = worker.make_sample(SampleTask(cfg, 0, i))
        assert res.ok, res.failure
        out[i] = res.files
    return out


def _tree(root: pathlib.Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def in_order(config_file):
    return _make(_config(config_file), range(NUM))


def test_views_of_a_scene_share_the_person_and_differ_in_the_view(in_order):
    gts = {i: np.load(__import__("io").BytesIO(f["gt.npz"])) for i, f in in_order.items()}
    labels = {i: json.loads(f["labels.json"]) for i, f in in_order.items()}
    for i in range(NUM):
        g = i - i % K
        assert labels[i]["scene"] == {"index": g, "views_per_scene": K}
        assert labels[i]["sample"] == i and "rgb.png" not in in_order[i]
        for key in ("pose", "phenotype", "global_orient", "transl", "joints3d"):
            assert np.array_equal(gts[i][key], gts[g][key]), (i, key)
        assert labels[i]["preset"] == labels[g]["preset"] and labels[i]["scene_seed"] == labels[g]["scene_seed"]
        if i != g:  # another view of the same scene: its own camera, robot pose and scan
            assert not np.allclose(gts[i]["world_from_camera"], gts[g]["world_from_camera"])
            assert in_order[i]["lidar.npz"] != in_order[g]["lidar.npz"]
    # different scenes: different people
    assert not np.array_equal(gts[0]["phenotype"], gts[K]["phenotype"])


def test_the_scene_cache_never_changes_a_sample(config_file, in_order):
    """Samples made in another order (each worker of a pool sees some views of a scene, in any
    order, with other scenes in between) are byte-identical."""
    other = _make(_config(config_file), [4, 1, 5, 3, 0, 2])
    assert other.keys() == in_order.keys()
    for i in in_order:
        assert other[i] == in_order[i], i


def test_render_free_labels_equal_the_blender_paths(config_file, in_order):
    """The same seed with RGB (Blender builds the scene and renders it, Workbench here): the same
    scene, person, robot pose, camera, keypoints and flags, and every ground-truth file."""
    pytest.importorskip("bpy")
    with_rgb = _make(_config(config_file, rgb=True), [0, 1, 3])
    for i, files in with_rgb.items():
        assert "rgb.png" in files
        for name, data in in_order[i].items():
            if name != "coco.json":  # the image's file name
                assert files[name] == data, (i, name)
        a, b = json.loads(files["coco.json"]), json.loads(in_order[i]["coco.json"])
        assert a["annotation"] == b["annotation"]
        lab = json.loads(files["labels.json"])
        assert lab["camera"] == json.loads(in_order[i]["labels.json"])["camera"]


def _complete(out: pathlib.Path) -> list[str]:
    d = out / "samples"
    return sorted(p.name for p in d.iterdir() if not p.name.startswith(".")) if d.is_dir() else []


def _cmd(out, config_file):
    return [sys.executable, "-m", "studio.cli", "generate", "--out", str(out), "--num", str(NUM),
            "--config", str(config_file), "--no-progress"]


def test_killed_render_free_run_resumes_to_the_same_files(config_file, in_order, tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    out = tmp_path / "killed"
    proc = subprocess.Popen(_cmd(out, config_file), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env, start_new_session=True)
    try:
        t0 = time.time()
        while len(_complete(out)) < 2:
            assert proc.poll() is None, proc.stdout.read()
            assert time.time() - t0 < 120
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its worker
        proc.wait(timeout=60)
    done = _complete(out)
    assert 2 <= len(done) < NUM
    for n in done:  # a sample folder with its final name is whole
        assert all((out / "samples" / n / f).is_file() for f in layout.SAMPLE_FILES if f != layout.RGB_FILE)
    before = {n: _tree(out / "samples" / n) for n in done}
    assert cli.main(_cmd(out, config_file)[3:]) == 0
    assert _complete(out) == [layout.sample_name(i) for i in range(NUM)]
    assert all(_tree(out / "samples" / n) == before[n] for n in done)  # complete samples are kept as they were
    for i in range(NUM):  # every sample is what an uninterrupted worker makes, byte for byte
        d = out / "samples" / layout.sample_name(i)
        assert sorted(p.name for p in d.iterdir()) == sorted([*in_order[i], layout.MANIFEST_FILE])
        for name, data in in_order[i].items():
            assert (d / name).read_bytes() == data, (i, name)
    with np.load(out / "labels.npz") as z:
        assert list(z["index"]) == list(range(NUM))
