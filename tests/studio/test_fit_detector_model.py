"""``hmr-studio fit-detector-model``: BlazePose on a small real generate dataset (Cycles), the fit,
the folder rules; and the committed BlazePose-like model is what its committed data give."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from pipeline.estimation.detector_models import DEFAULT_BLAZEPOSE_MODEL, BlazePoseLikeDetectorModel
from studio import cli
from studio.fit_detector_model import refit_folder

CONFIG = """
name: detector-fit-test
scenes: {standing: 1.0}
poses: {split: training}
camera: {image_size: [320, 240], distance_m: [2.0, 2.5], look_at: [Pelvis], views_per_scene: 3}
sensors:
  render: {engine: cycles, samples: 4, denoise: true}
occluders:
  blanket: {probability: 0.0}
  furniture: {probability: 0.0}
  arm: {probability: 0.0}
"""


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("fdm")
    cfg = root / "gen.yaml"
    cfg.write_text(CONFIG)
    out = root / "ds"
    assert cli.main(["generate", "--out", str(out), "--num", "3", "--config", str(cfg), "--no-progress"]) == 0
    return out


def test_fit_on_real_renders_writes_the_model_and_resumes(mediapipe, dataset, tmp_path, capsys):
    out = tmp_path / "fit"
    assert cli.main(["fit-detector-model", "--dataset", str(dataset), "--out", str(out)]) == 0
    for f in ("model.json", "detections.npz", "truth.npz", "fit.png"):
        assert (out / f).is_file(), f
    rec = json.loads((out / "model.json").read_text())
    model = BlazePoseLikeDetectorModel.from_dict(rec["model"])
    st = rec["statistics"]
    assert st["views"] == 3 and st["found"] >= 1  # whole standing bodies at 2-2.5 m: BlazePose sees them
    assert model.image_size == (320, 240) and st["segmenter"]["images"] == 3
    assert st["segmenter"]["iou_median_when_found"] > 0.5
    # the landmarks are BlazePose's on these images: a found view's visible keypoints lie near the truth
    vis = [st["per_keypoint"][k]["visible"]["median_px"] for k in st["per_keypoint"]]
    assert np.nanmedian([v for v in vis if v is not None]) < 15
    before = (out / "detections.npz").read_bytes()
    capsys.readouterr()
    assert cli.main(["fit-detector-model", "--dataset", str(dataset), "--out", str(out)]) == 0
    assert "3 already detected, 0 to run" in capsys.readouterr().out
    assert (out / "detections.npz").read_bytes() == before
    assert refit_folder(out)[0] == model


def test_bad_dataset_and_foreign_folder_are_refused_untouched(tmp_path, capsys):
    assert cli.main(["fit-detector-model", "--dataset", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert "labels.npz" in capsys.readouterr().err and not (tmp_path / "o").exists()
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "labels.npz").write_bytes(b"not a zip")
    assert cli.main(["fit-detector-model", "--dataset", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "cannot be read" in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_a_render_free_dataset_is_refused_before_anything_is_written(tmp_path, capsys):
    """BlazePose reads rgb.png; a --no-rgb dataset has none (BlazePose ran on its instance.png)."""
    cfg = tmp_path / "gen.yaml"
    cfg.write_text(CONFIG)
    ds = tmp_path / "ds"
    assert cli.main(["generate", "--out", str(ds), "--num", "1", "--config", str(cfg), "--no-rgb", "--no-progress"]) == 0
    capsys.readouterr()
    assert cli.main(["fit-detector-model", "--dataset", str(ds), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "holds no Cycles renders" in err and "--no-rgb" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


def test_the_committed_model_is_the_fit_of_its_committed_data():
    folder = DEFAULT_BLAZEPOSE_MODEL.parent
    model, stats, data = refit_folder(folder)
    # equal to the last bits where the machine that fitted it ran; elsewhere to float rounding (the
    # Intel Xeon of session 15: found_weights' first value 0.30905384232643485 -> 0.3090538423264351)
    committed = BlazePoseLikeDetectorModel.load()
    for field in dataclasses.fields(BlazePoseLikeDetectorModel):
        a, b = getattr(model, field.name), getattr(committed, field.name)
        if isinstance(b, str):
            assert a == b, field.name
        else:
            np.testing.assert_allclose(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64),
                                       rtol=1e-9, atol=1e-12, err_msg=field.name)
    rec = json.loads(DEFAULT_BLAZEPOSE_MODEL.read_text())
    assert stats["found"] == rec["statistics"]["found"] and len(data) == rec["statistics"]["views"]
