"""pipeline.parsing's bounds: a tiny hostile file cannot exhaust memory or the stack (aliases,
nesting, size), a file that is not UTF-8 is one line, error messages never print an unbounded value,
and scientific notation (2e-2) reads as a number in every file kind."""
from __future__ import annotations

import time

import pytest

from pipeline import parsing
from pipeline.parsing import SpecError, load_yaml, parse_yaml, read_text, short_repr
from pipeline.scene.spec import load_scene, parse_scene

LAUGHS = "\n".join(
    ['a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    + [f"{c}: &{c} [{', '.join([f'*{p}'] * 9)}]" for p, c in zip("abcdefgh", "bcdefghi")]
) + "\n"  # 9**9 = 387 million strings from 600 bytes
MERGE_LAUGHS = "a: &a {x: 1, y: 2}\n" + "".join(
    f"{c}: &{c} {{<<: [{', '.join([f'*{p}'] * 8)}]}}\n" for p, c in zip("abcdefgh", "bcdefghi"))

HOSTILE = {
    "billion_laughs": (LAUGHS, "billion laughs"),
    "merge_key_laughs": (MERGE_LAUGHS, "billion laughs"),
    "recursive_alias": ("a: &a [1, *a]\n", "recursive alias"),
    "deep_flow": ("a: " + "[" * 5000 + "]" * 5000 + "\n", "nested more than"),
    "deep_block": ("".join(" " * i + f"k{i}:\n" for i in range(100)) + " " * 100 + "v: 1\n", "nested more than"),
    "alias_chain": ("a0: &a0 [1]\n" + "".join(f"a{i}: &a{i} [*a{i - 1}]\n" for i in range(1, 200)), "nested more than"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_hostile_yaml_is_refused_quickly_in_one_line(case, tmp_path):
    text, needle = HOSTILE[case]
    assert len(text.encode()) < 20_000
    t = time.perf_counter()
    with pytest.raises(SpecError) as e:
        parse_yaml(text, "s.yaml")
    msg = str(e.value)
    assert msg.startswith("s.yaml: refused: ") and needle in msg and "\n" not in msg and len(msg) < 200, msg
    p = tmp_path / "f.yaml"
    p.write_text(text)
    with pytest.raises(ValueError, match="refused"):
        load_yaml(p)  # pose libraries, joint limits, robot.yaml
    with pytest.raises(SpecError, match="refused"):
        load_scene(str(p))
    from studio.generate.config import load_config

    with pytest.raises(SpecError, match="refused"):
        load_config(str(p))
    assert time.perf_counter() - t < 10.0


def test_aliases_within_the_bounds_still_work():
    text = "base: &b {x: 1, y: [1, 2]}\nd:\n  <<: *b\n  x: 3\nl: [*b, *b]\n"
    assert parse_yaml(text, "s.yaml") == {"base": {"x": 1, "y": [1, 2]}, "d": {"x": 3, "y": [1, 2]},
                                          "l": [{"x": 1, "y": [1, 2]}, {"x": 1, "y": [1, 2]}]}
    wide = "a: [" + ", ".join(["1"] * 50_000) + "]\n"  # many values, no aliases: under the bound
    assert len(parse_yaml(wide, "s.yaml")["a"]) == 50_000


def test_size_is_bounded_without_reading_everything(tmp_path):
    p = tmp_path / "big.yaml"
    p.write_bytes(b"a: " + b"x" * parsing.MAX_YAML_BYTES + b"\n")
    for load in (load_yaml, read_text, lambda q: load_scene(str(q))):
        with pytest.raises(ValueError, match="larger than"):
            load(p)
    with pytest.raises(SpecError, match="larger than"):
        parse_yaml("a: " + "x" * parsing.MAX_YAML_BYTES, "s.yaml")


def test_not_utf8_is_one_line(tmp_path):
    p = tmp_path / "scene.yaml"
    p.write_bytes(b"name: caf\xe9\n")  # Latin-1
    for load in (lambda q: load_scene(str(q)), load_yaml):
        with pytest.raises(ValueError) as e:
            load(p)
        assert str(e.value) == f"{p}: not UTF-8 text (byte 0xe9 at offset 9); save the file as UTF-8"
    from studio.generate.config import load_config

    with pytest.raises(SpecError, match="not UTF-8 text"):
        load_config(str(p))
    with pytest.raises(SpecError) as e:
        parse_yaml("a: b\x00c\n", "s.yaml")  # a character YAML does not allow: one line too
    assert "\n" not in str(e.value) and "not valid YAML" in str(e.value)


def test_scientific_notation_is_a_number(tmp_path):
    assert parse_yaml("a: 2e-2\nb: 1e5\nc: 1.5E+3\nd: -3e1\ne: '2e-2'\nf: 1.0e5\n", "s.yaml") == {
        "a": 0.02, "b": 100000.0, "c": 1500.0, "d": -30.0, "e": "2e-2", "f": 100000.0}
    p = tmp_path / "scene.yaml"
    p.write_text("lidar: {noise_sigma_m: 2e-2}\ntouch: {noise_sigma_m: 1e-2}\n")
    spec = load_scene(str(p))
    assert spec.lidar.noise_sigma_m == 0.02 and spec.touch.noise_sigma_m == 0.01
    from studio.generate.config import load_config

    p.write_text("camera: {look_at_jitter_m: 5e-2}\n")
    assert load_config(str(p)).camera.look_at_jitter_m == 0.05
    p.write_text("stow: {arm_lift_joint: 1e-3}\n")
    assert load_yaml(p) == {"stow": {"arm_lift_joint": 0.001}}  # robot.yaml goes through load_yaml


def test_error_messages_cut_long_values():
    huge = "x" * 100_000
    with pytest.raises(SpecError) as e:
        parse_scene({"human": {"support": huge}}, "s.yaml")
    assert len(str(e.value)) < 300 and str(e.value).endswith("...)")
    with pytest.raises(SpecError) as e:
        parse_scene({"humn": list(range(100_000))}, "s.yaml")
    assert len(str(e.value)) < 300
    with pytest.raises(SpecError) as e:
        parse_yaml(f"? {huge}\n: 1\n? {huge}\n: 2\n", "s.yaml")  # a duplicate key, itself huge
    assert len(str(e.value)) < 200 and "duplicate key" in str(e.value)
    loop: list = [1]
    loop.append(loop)
    assert short_repr(loop) == "[1, [...]]"
    assert short_repr([0.5, 1.0]) == "[0.5, 1.0]" and short_repr((1,)) == "(1,)" and short_repr({"a": 1}) == "{'a': 1}"
    assert len(short_repr(list(range(10**6)))) == parsing.MAX_VALUE_CHARS
