"""``generate``: bad input is one line naming the file/flag, key and value, exit code 2, nothing
written; and the draws of a sample depend on (config, seed, index) alone (no Blender here)."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from studio import cli
from studio.generate import layout
from studio.generate.config import load_config, parse_config
from studio.generate.sample import draw_sample

CONFIG_CASES = {
    "unknown_key": ("camera: {distanse_m: [0.5, 1.0]}\n", ["camera.distanse_m", "[0.5, 1.0]"]),
    "wrong_type": ("camera: {distance_m: far}\n", ["camera.distance_m", "'far'"]),
    "min_above_max": ("camera: {distance_m: [1.5, 0.4]}\n", ["camera.distance_m", "min must be <= max", "[1.5, 0.4]"]),
    "out_of_range": ("occluders: {blanket: {probability: 1.5}}\n", ["occluders.blanket.probability", "1.5"]),
    "unknown_preset": ("scenes: {flying: 1.0}\n", ["scenes.flying", "unknown scene preset", "1.0"]),
    "negative_weight": ("scenes: {standing: -1}\n", ["scenes.standing", "-1"]),
    "bad_joint": ("camera: {look_at: [Spine, Nose]}\n", ["camera.look_at[1]", "'Nose'"]),
    "bad_engine": ("sensors: {render: {engine: eevee}}\n", ["sensors.render.engine", "'eevee'"]),
    "bad_choice": ("poses: {source: mocap}\n", ["poses.source", "'mocap'"]),
    "bad_split": ("poses: {split: train}\n", ["poses.split", "'train'"]),
    "tiny_image": ("camera: {image_size: [8, 480]}\n", ["camera.image_size[0]", "8"]),
    "not_a_mapping": ("- 1\n- 2\n", ["a generate config must be a mapping"]),
    "bad_yaml": ("camera: [unclosed\n", ["not valid YAML"]),
    "lidar_range_reversed": ("sensors: {lidar: {range_m: [20, 0.05]}}\n", ["sensors.lidar.range_m", "must increase",
                                                                          "[20, 0.05]"]),
}


def _lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.strip()]


@pytest.mark.parametrize("case", sorted(CONFIG_CASES))
def test_bad_config_file(case, tmp_path, capsys):
    text, needles = CONFIG_CASES[case]
    cfg = tmp_path / "gen.yaml"
    cfg.write_text(text)
    out = tmp_path / "out"
    assert cli.main(["generate", "--out", str(out), "--num", "3", "--config", str(cfg)]) == 2
    lines = _lines(capsys.readouterr().err)
    assert len(lines) == 1, lines
    assert str(cfg) in lines[0]
    for n in needles:
        assert n in lines[0], lines[0]
    assert not out.exists()


ARG_CASES = {
    "num_zero": (["--num", "0"], ["--num", "'0'"]),
    "num_text": (["--num", "ten"], ["--num", "'ten'"]),
    "num_huge": (["--num", "1000000000"], ["--num", "'1000000000'"]),
    "seed_negative": (["--num", "2", "--seed", "-3"], ["--seed", "'-3'"]),
    "workers_zero": (["--num", "2", "--workers", "0"], ["--workers", "'0'"]),
    "shard_syntax": (["--num", "2", "--shard", "1of2"], ["--shard", "I/M", "'1of2'"]),
    "shard_index": (["--num", "2", "--shard", "2/2"], ["--shard", "'2/2'"]),
    "engine": (["--num", "2", "--engine", "spark"], ["--engine", "'spark'"]),
    "address_without_ray": (["--num", "2", "--address", "10.0.0.1:6379"], ["--address", "--engine ray", "'10.0.0.1:6379'"]),
    "missing_config": (["--num", "2", "--config", "nope.yaml"], ["--config", "'nope.yaml'"]),
    "config_is_a_folder": (["--num", "2", "--config", "."], ["--config", "is a folder", "'.'"]),
    "merge_into_nothing": (["--num", "2", "--merge"], ["--out", "does not exist", "--merge"]),
    "per_worker": (["--num", "2", "--max-samples-per-worker", "0"], ["--max-samples-per-worker", "'0'"]),
}


@pytest.mark.parametrize("case", sorted(ARG_CASES))
def test_bad_arguments(case, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args, needles = ARG_CASES[case]
    out = tmp_path / "out"
    assert cli.main(["generate", "--out", str(out), *args]) == 2
    lines = _lines(capsys.readouterr().err)
    assert len(lines) == 1, lines
    for n in needles:
        assert n in lines[0], lines[0]
    assert not out.exists()


def test_out_folder_of_another_dataset(tmp_path, capsys):
    out = tmp_path / "ds"
    cfg = parse_config({}, "<defaults>")
    layout.write_identity(out, cfg, seed=0)
    before = sorted(p.name for p in out.iterdir())
    assert cli.main(["generate", "--out", str(out), "--num", "2", "--seed", "5"]) == 2
    lines = _lines(capsys.readouterr().err)
    assert len(lines) == 1 and "another config or seed" in lines[0] and "seed 5" in lines[0], lines
    assert sorted(p.name for p in out.iterdir()) == before
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "notes.txt").write_text("x")
    assert cli.main(["generate", "--out", str(tmp_path / "foreign"), "--num", "2"]) == 2
    assert "not a dataset folder" in capsys.readouterr().err


def test_a_run_into_another_configs_folder_names_the_first_differing_setting(tmp_path, capsys):
    out = tmp_path / "ds"
    layout.write_identity(out, parse_config({}, "<defaults>"), seed=0)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert cli.main(["generate", "--out", str(out), "--num", "2", "--no-rgb"]) == 2
    lines = _lines(capsys.readouterr().err)
    assert len(lines) == 1 and "first differing setting sensors.rgb: True there, False here" in lines[0], lines
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_merge_into_an_empty_folder_makes_no_dataset(tmp_path, capsys):
    out = tmp_path / "empty"
    out.mkdir()
    assert cli.main(["generate", "--out", str(out), "--num", "2", "--merge"]) == 2
    assert "holds no dataset" in capsys.readouterr().err
    assert not any(out.iterdir())


def test_an_empty_out_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["generate", "--out", "", "--num", "2"]) == 2
    assert "--out: must name a folder" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_bad_config_through_the_installed_command(tmp_path):
    """The real command line (a subprocess): one line on stderr, exit code 2, nothing written."""
    cfg = tmp_path / "gen.yaml"
    cfg.write_text("lighting: {sun_strength: [2.0, bright]}\n")
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "studio.cli", "generate", "--out", str(out), "--num", "5",
                           "--config", str(cfg)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    lines = _lines(proc.stderr)
    assert len(lines) == 1 and str(cfg) in lines[0] and "lighting.sun_strength[1]" in lines[0] and "'bright'" in lines[0]
    assert not out.exists()


def test_defaults_need_no_file():
    cfg = load_config(None)
    assert cfg.camera.distance_m == (0.4, 1.5) and set(cfg.scenes) == {"standing", "sitting", "lying"}
    assert parse_config({"camera": {"image_size": [320, 240]}}).camera.distance_m == (0.4, 1.5)  # merged over defaults


def test_sample_draws_depend_on_seed_and_index_only():
    cfg = load_config(None)
    a = [draw_sample(cfg, 7, i) for i in (5, 3, 9)]
    b = {i: draw_sample(cfg, 7, i) for i in (9, 5, 3)}  # another order, as another worker would
    for d in a:
        assert d == b[d.index]
    assert draw_sample(cfg, 7, 5).spec != draw_sample(cfg, 7, 6).spec
    assert draw_sample(cfg, 7, 5).spec != draw_sample(cfg, 8, 5).spec
    assert draw_sample(cfg, 7, 5, attempt=1).spec != draw_sample(cfg, 7, 5).spec
    # over a few indices, the defaults draw every preset, blankets only on beds and chairs
    draws = [draw_sample(cfg, 0, i) for i in range(20)]
    assert {d.preset for d in draws} == {"standing", "sitting", "lying"}
    assert all(d.spec.human.support in ("bed", "chair") for d in draws if d.spec.blanket.enabled)
    assert any(d.spec.blanket.enabled for d in draws) and any(d.arm_raised for d in draws) and any(d.table for d in draws)


def test_pose_split_draws_only_its_poses_and_the_default_keeps_the_digest():
    from pipeline.body.pose_library import held_out_poses
    from studio.generate.config import config_digest

    held = set(held_out_poses())
    for split, want in (("training", False), ("test", True)):
        cfg = parse_config({"poses": {"split": split}})
        bases = [draw_sample(cfg, 0, i).pose_base for i in range(40)]
        assert all((b in held) == want for b in bases), (split, bases)
    default = load_config(None)
    assert config_digest(parse_config({"poses": {"split": "all"}}), 0) == config_digest(default, 0)
    assert config_digest(parse_config({"poses": {"split": "training"}}), 0) != config_digest(default, 0)
    # the default draws are those of a config without the key (datasets made before it resume)
    assert [draw_sample(default, 0, i) for i in range(6)] == [
        draw_sample(parse_config({"poses": {"split": "all"}}), 0, i) for i in range(6)]


def test_npz_bytes_do_not_depend_on_the_time(tmp_path):
    import time

    arrays = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "name": np.array(["x", "yz"])}
    first = layout.npz_bytes(arrays)
    time.sleep(2.1)  # the zip timestamp resolution
    assert layout.npz_bytes(arrays) == first
    (tmp_path / "a.npz").write_bytes(first)
    with np.load(tmp_path / "a.npz") as z:
        assert np.array_equal(z["a"], arrays["a"]) and list(z["name"]) == ["x", "yz"]


def test_the_default_render_is_four_samples_with_the_fast_prefilter_and_blender_defaults_keep_digests():
    from studio.generate.config import config_digest

    default = load_config(None)
    r = default.sensors.render
    assert (r.engine, r.samples, r.denoise, r.denoise_prefilter, r.denoise_quality) == ("cycles", 4, True, "fast", "high")
    # a render section merges over the default (keys not given keep generate's values)
    assert parse_config({"sensors": {"render": {"samples": 16}}}).sensors.render.denoise_prefilter == "fast"
    # Blender's own denoiser settings are left out of the digest: a config written before the keys
    # existed (16 samples, the accurate prefilter) keeps its dataset's identity
    old = parse_config({"sensors": {"render": {"samples": 16, "denoise_prefilter": "accurate"}}})
    old_q = parse_config({"sensors": {"render": {"samples": 16, "denoise_prefilter": "accurate",
                                                 "denoise_quality": "high"}}})
    assert config_digest(old, 0) == config_digest(old_q, 0) != config_digest(default, 0)
    assert config_digest(parse_config({"sensors": {"render": {"denoise_quality": "fast"}}}), 0) != config_digest(default, 0)
    with pytest.raises(ValueError, match="denoise_prefilter"):  # SpecError is a ValueError
        parse_config({"sensors": {"render": {"denoise_prefilter": "medium"}}})
