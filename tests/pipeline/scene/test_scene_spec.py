"""Scene spec: presets load, every field is validated, errors name file, key and value."""
from __future__ import annotations

import pytest
import yaml

from pipeline.scene.spec import SceneSpec, SpecError, dump_scene, load_scene, parse_scene, preset_names


def test_presets_load():
    assert {"standing", "sitting", "lying"} <= set(preset_names())
    supports = {n: load_scene(n).human.support for n in ("standing", "sitting", "lying")}
    assert supports == {"standing": "floor", "sitting": "chair", "lying": "bed"}
    spec = load_scene("standing")
    assert spec.camera.image_size == (640, 480) and spec.camera.hfov_rad == pytest.approx(1.047)
    assert all(v.distance_m == 0.7 and 0.9 <= v.height_m <= 1.3 for v in spec.views)


def test_round_trip_through_yaml():
    spec = load_scene("sitting")
    again = parse_scene(yaml.safe_load(dump_scene(spec)), "dump")
    assert again == spec


@pytest.mark.parametrize(
    "data, needles",
    [
        ({"humn": {}}, ["humn", "unknown key"]),
        ({"human": {"support": "sofa"}}, ["human.support", "'sofa'"]),
        ({"human": {"yaw_deg": "north"}}, ["human.yaw_deg", "'north'"]),
        ({"views": [{"distance_m": -0.7}]}, ["views[0].distance_m", "-0.7"]),
        ({"views": [{"name": "a"}, {"name": "a"}]}, ["views[1].name", "duplicate"]),
        ({"camera": {"image_size": [640]}}, ["camera.image_size", "[640]"]),
        ({"seed": 1.5}, ["seed", "1.5"]),
        ({"render": {"engine": "eevee"}}, ["render.engine", "'eevee'"]),
        ({"human": {"appearance": {"skin": [2, 0, 0]}}}, ["human.appearance.skin[0]", "2"]),
    ],
)
def test_errors_name_key_and_value(data, needles):
    with pytest.raises(SpecError) as e:
        parse_scene(data, "my.yaml")
    msg = str(e.value)
    assert msg.startswith("my.yaml: ") and "\n" not in msg
    for n in needles:
        assert n in msg


def test_defaults():
    assert parse_scene({}) == SceneSpec()


def test_unknown_file_and_preset(tmp_path):
    with pytest.raises(SpecError, match="presets"):
        load_scene("nope")
    with pytest.raises(SpecError, match="not found"):
        load_scene(str(tmp_path / "missing.yaml"))


@pytest.mark.parametrize(
    "text, key, line",
    [
        ("name: a\nseed: 1\nname: b\n", "name", 3),  # top level
        ("human:\n  support: chair\n  yaw_deg: 10\n  support: bed\n", "support", 4),  # nested
        ("views:\n  - name: front\n    distance_m: 0.6\n    distance_m: 0.8\n", "distance_m", 4),  # in a list item
    ],
)
def test_duplicate_key_in_a_scene_file(tmp_path, text, key, line):
    path = tmp_path / "scene.yaml"
    path.write_text(text)
    with pytest.raises(SpecError) as e:
        load_scene(str(path))
    assert str(e.value) == f"{path}: duplicate key {key!r} (line {line})"


def test_invalid_yaml_scene_file(tmp_path):
    path = tmp_path / "scene.yaml"
    path.write_text("human: [unclosed\n")
    with pytest.raises(SpecError, match=r"scene\.yaml: not valid YAML at line 2"):
        load_scene(str(path))
