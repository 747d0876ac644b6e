"""``hmr-studio generate``: real Blender renders (Cycles, small images) in real worker processes.

One reference dataset (4 samples, one worker restarted every 2 samples) is made once; every other
way of making the same dataset (2 workers, shards + merge, a killed and resumed run, a worker
killed mid-run, the Ray engine on a local cluster) must give byte-identical files.
"""
from __future__ import annotations

import hashlib
import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

from studio import cli
from studio.generate import layout

NUM = 4
# Cycles (denoised) at a small size: the byte-identity checks below cover Cycles across processes
# and thread counts; a low-resolution blanket keeps the cloth simulation short.
CONFIG = """
name: test-set
scenes: {standing: 1.0, sitting: 1.0, lying: 1.0}
camera: {image_size: [128, 96]}
sensors:
  render: {engine: cycles, samples: 4, denoise: true}
  touch_contacts: 1
occluders:
  blanket: {probability: 0.5, resolution: 16, frames: 12}
  furniture: {probability: 0.4}
  arm: {probability: 0.3}
"""


@pytest.fixture(scope="module")
def config_file(tmp_path_factory) -> pathlib.Path:
    p = tmp_path_factory.mktemp("cfg") / "gen.yaml"
    p.write_text(CONFIG)
    return p


def _gen(out, config_file, *extra) -> int:
    return cli.main(["generate", "--out", str(out), "--num", str(NUM), "--config", str(config_file),
                     "--no-progress", *map(str, extra)])


def _tree(root: pathlib.Path) -> dict[str, str]:
    """Relative path -> sha256 of every file under ``root``."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _assert_same(a: pathlib.Path, b: pathlib.Path) -> None:
    ta, tb = _tree(a), _tree(b)
    assert sorted(ta) == sorted(tb), set(ta) ^ set(tb)
    differ = [k for k in ta if ta[k] != tb[k]]
    assert not differ, differ


@pytest.fixture(scope="module")
def reference(tmp_path_factory, config_file) -> pathlib.Path:
    out = tmp_path_factory.mktemp("gen") / "ref"
    assert _gen(out, config_file, "--workers", 1, "--max-samples-per-worker", 2) == 0
    return out


def _env():
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def test_sample_files_and_occluders(reference):
    names = sorted(p.name for p in (reference / "samples").iterdir())
    assert names == [layout.sample_name(i) for i in range(NUM)]
    kinds = set()
    for n in names:
        d = reference / "samples" / n
        for f in layout.SAMPLE_FILES + ("touch.json",):
            assert (d / f).is_file(), (n, f)
        lab = json.loads((d / "labels.json").read_text())
        w, h = lab["camera"]["image_size"]
        assert (w, h) == (128, 96)
        rgb = cv2.imread(str(d / "rgb.png"), cv2.IMREAD_COLOR)
        inst = cv2.imread(str(d / "instance.png"), cv2.IMREAD_UNCHANGED)
        depth = np.load(d / "depth.npy")
        assert rgb.shape == (h, w, 3) and inst.shape == (h, w) and depth.shape == (h, w) and depth.dtype == np.float32
        assert rgb.std() > 5  # a real render, not a blank image
        human = inst == 1
        assert human.sum() == lab["visible_pixels"] > 0
        assert np.all(depth[human] > 0.1) and np.all(depth[human] < 3.0)
        assert 0.0 <= lab["truncation"] <= 1.0 and 0.0 <= lab["occlusion"] <= 1.0
        assert lab["amodal_pixels"] >= lab["visible_pixels"]
        # occlusion is what other objects hide: pixels of the blanket/robot/furniture where the person would be
        if lab["occlusion"] > 0:
            assert np.isin(inst, (2, 3, 4)).any()
        assert 0.4 - 1e-9 <= lab["view"]["distance_m"] <= 1.5 + 1e-9
        vis = np.load(d / "vertex_visibility.npy")
        assert vis.dtype == bool and vis.shape == (13718,) and vis.sum() == lab["num_visible_vertices"]
        with np.load(d / "lidar.npz") as z:
            assert z["ranges"].shape == (721,) and z["valid"].sum() == lab["lidar"]["returns"] > 0
        touches = json.loads((d / "touch.json").read_text())["touches"]
        assert len(touches) == 1 and "contact" in touches[0]
        kinds |= {k for k, v in lab["occluders"].items() if v}
        kinds.add(lab["preset"])
    # the test config's draws cover every occluder kind and more than one preset
    assert {"blanket", "side_table", "robot_arm_raised"} <= kinds
    assert len(kinds & {"standing", "sitting", "lying"}) >= 2


def test_coco_loads_evaluates_and_agrees_with_labels(reference):
    from pycocotools import mask as mask_util
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    coco = COCO(str(reference / "annotations" / "person_keypoints.json"))
    labels = np.load(reference / "labels.npz")
    assert len(coco.getImgIds()) == NUM and len(labels["imgname"]) == NUM
    assert coco.loadCats(1)[0]["keypoints"][0] == "nose" and len(coco.loadCats(1)[0]["keypoints"]) == 17
    for row, index in enumerate(labels["index"]):
        img = coco.loadImgs(int(index) + 1)[0]
        assert img["file_name"] == labels["imgname"][row] and (reference / img["file_name"]).is_file()
        ann = coco.loadAnns(coco.getAnnIds(imgIds=img["id"]))[0]
        k = np.array(ann["keypoints"], dtype=np.float64).reshape(17, 3)
        v = labels["keypoints_vis"][row]
        assert np.array_equal(k[:, 2], v)
        assert np.array_equal(v == 0, ~labels["keypoints_in_frame"][row])
        assert np.array_equal(v == 1, labels["keypoints_in_frame"][row] & labels["keypoints_occluded"][row])
        on = v > 0
        assert np.allclose(k[on, :2], labels["keypoints2d"][row][on], atol=1e-3)
        assert np.all(k[~on, :2] == 0)
        # 2D = K [R | t] 3D for the points in front of the camera
        K, T = labels["cam_int"][row], labels["cam_ext"][row]
        X = labels["keypoints3d"][row] @ T[:3, :3].T + T[:3, 3]
        assert np.allclose(X, labels["keypoints3d_cam"][row], atol=1e-9)
        front = X[:, 2] > 0.05
        uv = (X[front] @ K.T)[:, :2] / X[front, 2:3]
        assert np.allclose(uv, labels["keypoints2d"][row][front], atol=1e-4)
        # the mask is the visible person of instance.png; box and area follow from it
        inst = cv2.imread(str(reference / "samples" / layout.sample_name(index) / "instance.png"), cv2.IMREAD_UNCHANGED)
        m = coco.annToMask(ann)
        assert np.array_equal(m.astype(bool), inst == 1)
        assert ann["area"] == m.sum() == labels["area"][row]
        ys, xs = np.nonzero(m)
        assert ann["bbox"] == [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]
        assert np.allclose(labels["bbox"][row], ann["bbox"])
        assert ann["truncation"] == pytest.approx(labels["truncation"][row], abs=1e-6)
        assert mask_util.area(ann["segmentation"]) == ann["area"]
    assert labels["pose"].shape == (NUM, 19, 3) and labels["shape"].shape == (NUM, 6)
    assert labels["cam_ext"].shape == (NUM, 4, 4) and labels["joints2d"].shape == (NUM, 17, 2)

    def evaluate(shift_px: float) -> float:
        dets = []
        for a in coco.loadAnns(coco.getAnnIds()):
            k = np.array(a["keypoints"], dtype=np.float64).reshape(17, 3)
            k[:, 0] += shift_px
            dets.append({"image_id": a["image_id"], "category_id": 1, "keypoints": k.ravel().tolist(), "score": 1.0})
        ev = COCOeval(coco, coco.loadRes(dets), "keypoints")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
        return float(ev.stats[0])

    assert evaluate(0.0) == pytest.approx(1.0)
    assert evaluate(12.0) < 0.9  # the evaluation really compares keypoints


def test_card_and_failures_file(reference):
    card = (reference / "README.md").read_text()
    assert "| complete | 4 |" in card and "## Truncation and occlusion" in card
    assert "card/contact_sheet.png" in card and "card/histograms.png" in card
    sheet = cv2.imread(str(reference / "card" / "contact_sheet.png"))
    assert sheet is not None and sheet.shape[1] == 4 * 320 + 3 * 4
    assert json.loads((reference / "failures.json").read_text()) == {"failed": [], "count": 0}
    ident = (reference / "generate.yaml").read_text()
    assert "digest:" in ident and "test-set" in ident


def test_two_workers_and_shards_give_the_same_files(reference, config_file, tmp_path):
    two = tmp_path / "two"
    assert _gen(two, config_file, "--workers", 2) == 0
    _assert_same(reference, two)

    sharded = tmp_path / "sharded"
    assert _gen(sharded, config_file, "--shard", "1/2") == 0
    # a shard writes only its samples; the dataset files describe what is present
    assert sorted(p.name for p in (sharded / "samples").iterdir()) == ["00000001", "00000003"]
    coco = json.loads((sharded / "annotations" / "person_keypoints.json").read_text())
    assert [i["id"] for i in coco["images"]] == [2, 4]
    assert _gen(sharded, config_file, "--shard", "0/2", "--workers", 2) == 0
    assert _gen(sharded, config_file, "--merge") == 0
    _assert_same(reference, sharded)


def _complete_samples(out: pathlib.Path) -> list[str]:
    d = out / "samples"
    return sorted(p.name for p in d.iterdir() if not p.name.startswith(".")) if d.is_dir() else []


def _start(out, config_file, *extra):
    cmd = [sys.executable, "-m", "studio.cli", "generate", "--out", str(out), "--num", str(NUM),
           "--config", str(config_file), *map(str, extra)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env(),
                            start_new_session=True)


def _wait_for_samples(proc, out, n: int, timeout: float = 240.0) -> None:
    t0 = time.time()
    while len(_complete_samples(out)) < n:
        assert proc.poll() is None, proc.stdout.read()
        assert time.time() - t0 < timeout
        time.sleep(0.2)


def test_killed_run_resumes_to_the_same_dataset(reference, config_file, tmp_path):
    out = tmp_path / "killed"
    proc = _start(out, config_file, "--workers", 1)
    try:
        _wait_for_samples(proc, out, 1)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its workers (its own session)
        proc.wait(timeout=60)
    done = _complete_samples(out)
    assert 1 <= len(done) < NUM
    for n in done:  # a folder with a final name is always whole
        assert all((out / "samples" / n / f).is_file() for f in layout.SAMPLE_FILES)
    proc = subprocess.run([sys.executable, "-m", "studio.cli", "generate", "--out", str(out), "--num", str(NUM),
                           "--config", str(config_file)], capture_output=True, text=True, env=_env(), timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert f"{NUM - len(done)} samples to make, {len(done)} already finished" in proc.stdout
    assert "samples/s" in proc.stderr and "ETA" in proc.stderr  # the progress line
    _assert_same(reference, out)


def _worker_pids(driver: int) -> list[int]:
    """The pool's worker processes: children of the driver started by multiprocessing's spawn."""
    pids = []
    for proc in pathlib.Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            stat = (proc / "stat").read_text()
            cmd = (proc / "cmdline").read_bytes()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == driver and b"spawn_main" in cmd:
            pids.append(int(proc.name))
    return sorted(pids)


def test_worker_killed_mid_run_is_retried(reference, config_file, tmp_path):
    out = tmp_path / "crash"
    proc = _start(out, config_file, "--workers", 2)
    try:
        _wait_for_samples(proc, out, 1)
        workers = _worker_pids(proc.pid)
        assert workers
        os.kill(workers[0], signal.SIGKILL)
        stdout, _ = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, stdout
    assert "a worker process died; pool restarted" in stdout, stdout
    assert f"made {NUM}, failed 0" in stdout, stdout
    _assert_same(reference, out)


def test_ray_engine_on_a_local_cluster_gives_the_same_files(reference, config_file, tmp_path):
    out = tmp_path / "ray"
    assert _gen(out, config_file, "--engine", "ray", "--workers", 2) == 0
    _assert_same(reference, out)


def test_failing_samples_are_recorded_and_the_run_goes_on(tmp_path, capsys):
    cfg = tmp_path / "unreachable.yaml"
    # the HSR head camera cannot rise to 2.3 m: every view of every attempt fails
    cfg.write_text("camera: {height_m: [2.3, 2.4], view_draws: 2, image_size: [64, 48]}\n"
                   "scenes: {standing: 1}\nretries: {attempts: 2}\nsensors: {render: {engine: workbench}}\n")
    out = tmp_path / "fails"
    args = ["generate", "--out", str(out), "--num", "2", "--config", str(cfg), "--no-progress"]
    # every sample failed: the run goes on, records them, and exits 1 saying how many (a script can tell)
    assert cli.main(args) == 1
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last == f"hmr-studio: error: generate: 2 of 2 samples failed (reasons in {out / 'failures.json'})"
    rec = json.loads((out / "failures.json").read_text())
    assert rec["count"] == 2 and [f["index"] for f in rec["failed"]] == [0, 1]
    for f in rec["failed"]:
        assert f["kind"] == "error" and len(f["attempts"]) == 2
        assert "cannot take this view" in f["reason"] and "height_m=2.3" in f["reason"]
    assert _complete_samples(out) == []
    from pycocotools.coco import COCO

    assert COCO(str(out / "annotations" / "person_keypoints.json")).getImgIds() == []
    # a rerun skips the recorded failures (they fail the same way: same seed, same draws)
    before = _tree(out)
    assert cli.main(args) == 1
    assert _tree(out) == before


def test_render_free_gives_the_same_ground_truth(reference, config_file, tmp_path):
    """``--no-rgb``: every file of the reference's samples but rgb.png, byte for byte (blankets
    included: their cloth is still simulated); the COCO entry names instance.png; a rerun resumes."""
    out = tmp_path / "no_rgb"
    assert _gen(out, config_file, "--no-rgb") == 0
    for i in range(NUM):
        a, b = reference / "samples" / layout.sample_name(i), out / "samples" / layout.sample_name(i)
        names = sorted(p.name for p in b.iterdir())
        assert names == sorted(p.name for p in a.iterdir() if p.name != "rgb.png")
        for n in names:
            if n not in ("coco.json", "manifest.json"):  # the image's name; the dataset's digest
                assert (a / n).read_bytes() == (b / n).read_bytes(), (i, n)
        ca, cb = (json.loads((d / "coco.json").read_text()) for d in (a, b))
        assert ca["annotation"] == cb["annotation"]
        assert cb["image"]["file_name"] == f"samples/{layout.sample_name(i)}/instance.png"
        man = json.loads((b / "manifest.json").read_text())
        assert man["rgb"] is False and "rgb.png" not in man["files"]
        assert "rgb" not in json.loads((a / "manifest.json").read_text())
    with np.load(out / "labels.npz") as z:
        assert [str(s) for s in z["imgname"]] == [f"samples/{layout.sample_name(i)}/instance.png" for i in range(NUM)]
    before = _tree(out)
    assert _gen(out, config_file, "--no-rgb") == 0  # resumes: every sample verifies without rgb.png
    assert _tree(out) == before
