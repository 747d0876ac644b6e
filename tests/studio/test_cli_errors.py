"""Bad input: one line naming the key and the value, exit code 2, nothing written."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

GOOD = """
name: t
human:
  pose: standing/neutral
  support: floor
views:
  - {name: front, azimuth_deg: 0, height_m: 1.1, distance_m: 0.7}
"""

CASES = {
    "unknown_key": (GOOD.replace("support: floor", "support: floor\n  colour: red"), ["human.colour", "'red'"]),
    "wrong_type": (GOOD.replace("height_m: 1.1", "height_m: tall"), ["views[0].height_m", "'tall'"]),
    "missing_pose": (GOOD.replace("standing/neutral", "standing/moonwalk"), ["human.pose", "'standing/moonwalk'"]),
    "negative_distance": (GOOD.replace("distance_m: 0.7", "distance_m: -0.7"), ["views[0].distance_m", "-0.7"]),
    "pose_for_other_support": (GOOD.replace("support: floor", "support: chair"), ["human.pose", "'standing/neutral'"]),
    "bad_yaml": ("human: [unclosed\n", ["not valid YAML"]),
    "unknown_robot": (GOOD + "robot: {enabled: true, description: r2d2}\n", ["robot.description", "'r2d2'"]),
    "robot_arm_joint": (GOOD + "robot: {enabled: true, arm: {elbow_joint: 0.2}}\n", ["robot.arm.elbow_joint", "0.2"]),
    "robot_cannot_reach": (GOOD.replace("height_m: 1.1", "height_m: 2.4") + "robot: {enabled: true}\n",
                           ["views[front]", "cannot take this view", "height_m=2.4"]),
    "blanket_resolution": (GOOD + "blanket: {enabled: true, resolution: 2}\n", ["blanket.resolution", "2"]),
    "lidar_range_reversed": (GOOD + "lidar: {range_m: [20, 0.05]}\n", ["lidar.range_m", "must increase", "[20, 0.05]"]),
    "lidar_fov_reversed": (GOOD + "lidar: {fov_rad: [2, -2]}\n", ["lidar.fov_rad", "must increase", "[2, -2]"]),
}


def _run(args, tmp_path):
    env = dict(os.environ)
    return subprocess.run(
        [sys.executable, "-m", "studio.cli", *args], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300
    )


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_scene_file(case, tmp_path):
    text, needles = CASES[case]
    scene = tmp_path / "scene.yaml"
    scene.write_text(textwrap.dedent(text))
    out = tmp_path / "out"
    proc = _run(["render", "--scene", str(scene), "--out", str(out)], tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = [l for l in proc.stderr.splitlines() if l.strip() and not _is_library_noise(l)]
    assert len(lines) == 1, proc.stderr
    assert str(scene) in lines[0] or "YAML" in lines[0]
    for n in needles:
        assert n in lines[0], lines[0]
    assert not out.exists() or not any(out.iterdir())


def test_bad_view_argument(tmp_path):
    out = tmp_path / "out"
    proc = _run(["render", "--scene", "standing", "--view", "az=10,d=-1", "--out", str(out)], tmp_path)
    assert proc.returncode == 2
    line = [l for l in proc.stderr.splitlines() if l.strip() and not _is_library_noise(l)]
    assert len(line) == 1 and "distance_m" in line[0] and "-1" in line[0]
    assert not out.exists()


@pytest.mark.parametrize("view, needle", [("az=0,az=90", "--view: az given twice"), ("", "--view: empty"),
                                          ("az=0,azimuth=90", "--view: azimuth given twice")])
def test_a_duplicated_or_empty_view_is_refused(view, needle, tmp_path):
    out = tmp_path / "out"
    proc = _run(["render", "--scene", "standing", f"--view={view}", "--out", str(out)], tmp_path)
    assert proc.returncode == 2
    lines = [l for l in proc.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert not out.exists()


def test_unknown_preset(tmp_path):
    proc = _run(["render", "--scene", "flying", "--out", str(tmp_path / "o")], tmp_path)
    assert proc.returncode == 2 and "flying" in proc.stderr and "standing" in proc.stderr


def _is_library_noise(line: str) -> bool:
    return False


@pytest.mark.parametrize("touch, needle", [("1,2", "--touch: expected three finite numbers"), ("a,b,c", "--touch: expected three numbers")])
def test_bad_touch_argument(touch, needle, tmp_path):
    out = tmp_path / "out"
    proc = _run(["render", "--scene", "standing", f"--touch={touch}", "--out", str(out)], tmp_path)
    assert proc.returncode == 2
    lines = [l for l in proc.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and needle in lines[0] and touch in lines[0], proc.stderr
    assert not out.exists()


def test_render_on_a_gpu_that_is_not_there_is_one_line_and_writes_nothing(tmp_path):
    """render.device: gpu where Cycles finds no GPU: refused before the folder is claimed."""
    probe = _run(["validate", "--scene", "standing"], tmp_path)
    assert probe.returncode == 0, probe.stderr
    has_gpu = subprocess.run([sys.executable, "-c", "from studio import render; print(bool(render.gpu_devices()[0]))"],
                             capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert has_gpu.returncode == 0, has_gpu.stderr[-2000:]
    if has_gpu.stdout.strip().endswith("True"):
        pytest.skip("this machine has a GPU for Cycles")
    scene = tmp_path / "gpu.yaml"
    scene.write_text(textwrap.dedent(GOOD) + "render: {device: gpu}\n")
    out = tmp_path / "out"
    proc = _run(["render", "--scene", str(scene), "--out", str(out)], tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = [l for l in proc.stderr.splitlines() if l.startswith("hmr-studio: error")]
    assert len(lines) == 1 and "render.device: gpu: Cycles finds no GPU" in lines[0] and str(scene) in lines[0]
    assert not out.exists()
