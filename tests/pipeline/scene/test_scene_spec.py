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


# ---------------------------------------------------------------------------------------------- physical bounds (issue 13)

@pytest.mark.parametrize(
    "data, needles",
    [
        ({"views": [{"distance_m": 1e9}]}, ["views[0].distance_m", "1000000000.0"]),
        ({"views": [{"distance_m": 2.9}], "robot": {"enabled": True}}, ["views[0].distance_m", "outside", "robot's base"]),
        ({"views": [{"height_m": 2.6}]}, ["views[0].height_m", "ceiling", "2.6"]),
        ({"views": [{"azimuth_deg": 1e6}]}, ["views[0].azimuth_deg"]),
        ({"views": [{"look_at": "Nose"}]}, ["views[0].look_at", "unknown joint", "'Nose'"]),
        ({"views": [{"look_at": [50.0, 0.0, 1.0]}]}, ["views[0].look_at", "inside the 6 x 6 x 2.6 m room"]),
        ({"camera": {"image_size": [200000, 150000]}}, ["camera.image_size[0]", "<= 8192", "200000"]),
        ({"camera": {"image_size": [8, 8]}}, ["camera.image_size[0]", ">= 16"]),
        ({"room": {"size": [1e9, 6.0]}}, ["room.size[0]", "<= 50"]),
        ({"human": {"position": [1e9, 0.0]}}, ["human.position[0]"]),
        ({"seed": 2**64}, ["seed", "<="]),
        ({"lights": {"sun_strength": 1e30}}, ["lights.sun_strength"]),
        ({"blanket": {"size": [1e6, 1.0]}}, ["blanket.size[0]"]),
        ({"lidar": {"range_m": [0.05, 1e9]}}, ["lidar.range_m[1]"]),
        ({"chair": {"seat_height": "tall"}}, ["chair.seat_height", "'tall'"]),
        ({"assist": {"enabled": True, "approach": [0, 0, 0]}}, ["assist.approach", "must not be zero"]),
        ({"assist": {"anchor": "Tail"}}, ["assist.anchor", "'Tail'"]),
    ],
)
def test_every_number_has_physical_bounds(data, needles):
    with pytest.raises(SpecError) as e:
        parse_scene(data, "my.yaml")
    msg = str(e.value)
    assert msg.startswith("my.yaml: ") and "\n" not in msg and len(msg) < 400
    for n in needles:
        assert n in msg, msg


@pytest.mark.parametrize(
    "name, needle",
    [
        ("a\x07b", "control characters"),
        ("a\nb", "control characters"),
        ("a\u202eb", "control characters"),       # a right-to-left override: invisible in a listing
        ("x" * 101, "at most 100 bytes"),
        ("é" * 51, "at most 100 bytes"),           # 102 bytes of UTF-8
        ("a/b", "no '/'"),
        ("a\\b", "no '/'"),
        (".front.partial", "must not start with '.'"),  # the writers' temporary names
        ("..", "must not start with '.'"),
        ("", "must not be empty"),
        (" front", "space"),
    ],
)
def test_view_names_are_checked_as_file_names(name, needle):
    with pytest.raises(SpecError) as e:
        parse_scene({"views": [{"name": name}]}, "my.yaml")
    msg = str(e.value)
    assert "views[0].name" in msg and needle in msg and "\n" not in msg, msg
    assert len(msg) < 300


def test_bounds_keep_every_preset_and_reasonable_views():
    for name in preset_names():
        load_scene(name)
    spec = parse_scene({"views": [{"name": "fern", "distance_m": 2.5, "height_m": 2.5, "azimuth_deg": -450.0},
                                  {"name": "naïve view 2", "look_at": [1.0, -2.0, 0.5]}],
                        "camera": {"image_size": [8192, 16]}})
    assert [v.name for v in spec.views] == ["fern", "naïve view 2"]
    with pytest.raises(SpecError, match="robot's base"):
        parse_scene({"views": [{"distance_m": 2.6}], "robot": {"enabled": True}})
