"""``hmr-studio train-estimator`` end to end (a few steps): it writes weights, config, log and
curves; a rerun resumes instead of retraining; a folder that is not its own is refused untouched."""
from __future__ import annotations

import json

from studio import cli


def test_train_resume_and_refuse(tmp_path, capsys):
    out = tmp_path / "tr"
    assert cli.main(["train-estimator", "--out", str(out), "--steps", "2", "--data-workers", "0"]) == 0
    for f in ("weights.pt", "checkpoint.pt", "config.json", "training_log.jsonl", "curves.png", "heldout.json"):
        assert (out / f).is_file(), f
    log = [json.loads(line) for line in (out / "training_log.jsonl").read_text().splitlines()]
    assert [h["step"] for h in log] == [0, 1] and all(h["nll_per_dim"] == h["nll_per_dim"] for h in log)
    before = (out / "weights.pt").read_bytes()
    assert cli.main(["train-estimator", "--out", str(out), "--steps", "2"]) == 0  # done: nothing retrained
    assert (out / "weights.pt").read_bytes() == before
    assert cli.main(["train-estimator", "--out", str(out), "--steps", "3"]) == 2  # other settings: refused
    user = tmp_path / "user"
    user.mkdir()
    (user / "notes.txt").write_text("mine")
    assert cli.main(["train-estimator", "--out", str(user), "--steps", "2"]) == 2
    assert sorted(p.name for p in user.iterdir()) == ["notes.txt"]
    assert "is not an hmr-studio train-estimator folder" in capsys.readouterr().err


def test_prefetched_batches_give_the_same_weights(tmp_path, capsys):
    """--data-workers draws the batches in another process: the weights do not depend on it."""
    a, b = tmp_path / "a", tmp_path / "b"
    assert cli.main(["train-estimator", "--out", str(a), "--steps", "2", "--data-workers", "0"]) == 0
    assert cli.main(["train-estimator", "--out", str(b), "--steps", "2", "--data-workers", "1"]) == 0
    assert (a / "weights.pt").read_bytes() == (b / "weights.pt").read_bytes()


def test_bad_mask_grid_is_refused_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "tr"
    assert cli.main(["train-estimator", "--out", str(out), "--steps", "2", "--mask-grid", "16by12"]) == 2
    assert "--mask-grid" in capsys.readouterr().err and not out.exists()
    assert cli.main(["train-estimator", "--out", str(out), "--steps", "2", "--keypoint-samples", "-1"]) == 2
    assert not out.exists()


def test_the_blazepose_like_detector_model_trains_other_weights(tmp_path, capsys):
    """--detector-model blazepose: the committed BlazePose-like model in the data (another identity,
    other weights than the simulated detector's), the selfie segmenter's measured missing rate."""
    import dataclasses

    from pipeline.estimation.detector_models import BlazePoseLikeDetectorModel, blazepose_training_data
    from studio.train_estimator import default_data_config

    sim, bp = tmp_path / "sim", tmp_path / "bp"
    assert cli.main(["train-estimator", "--out", str(sim), "--steps", "2", "--data-workers", "0"]) == 0
    assert cli.main(["train-estimator", "--out", str(bp), "--steps", "2", "--data-workers", "0",
                     "--detector-model", "blazepose"]) == 0
    assert (sim / "weights.pt").read_bytes() != (bp / "weights.pt").read_bytes()
    assert json.loads((bp / "config.json").read_text())["detector_model"] == "blazepose"
    # a folder of one detector model is refused to the other
    assert cli.main(["train-estimator", "--out", str(sim), "--steps", "2", "--detector-model", "blazepose"]) == 2
    cfg = blazepose_training_data(default_data_config())
    assert cfg.detector == BlazePoseLikeDetectorModel.load()
    assert cfg.mask_missing_probability >= default_data_config().mask_missing_probability
    assert dataclasses.replace(cfg, detector=None, mask_missing_probability=0.05) == default_data_config()


def test_a_refused_argument_writes_nothing(tmp_path, capsys):
    """Every check runs before the folder is claimed (--data-workers was checked after, leaving a
    marker and config.json that then refused a corrected run)."""
    out = tmp_path / "tr"
    assert cli.main(["train-estimator", "--out", str(out), "--steps", "2", "--data-workers", "-1"]) == 2
    assert "--data-workers: must be >= 0" in capsys.readouterr().err
    assert not out.exists()
