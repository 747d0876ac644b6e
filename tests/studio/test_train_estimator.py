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
