"""pipeline.parsing: the strict YAML loaders and the typed dataclass parser."""
from __future__ import annotations

import dataclasses
from typing import Optional, Union

import pytest

from pipeline.parsing import SpecError, fail, field, load_yaml, parse_dataclass, parse_value, parse_yaml


@dataclasses.dataclass(frozen=True)
class Inner:
    size: tuple[float, float] = field((1.0, 2.0), positive=True)
    mode: str = field("a", choices=("a", "b"))


@dataclasses.dataclass(frozen=True)
class Outer:
    name: str = field("x")
    count: int = field(3, lo=0, hi=10)
    scale: float = field(1.0, lo=0.0)
    flag: bool = field(False)
    inner: Inner = field(factory=Inner)
    items: tuple[Inner, ...] = field(factory=lambda: (Inner(),))
    tags: tuple[str, ...] = field((), allow_empty=True, choices=("p", "q"))
    extra: Optional[dict] = field(None)
    either: Union[str, float] = field("auto")


def parse(data):
    return parse_dataclass(Outer, data, Outer(), "f.yaml")


def test_defaults_and_merge():
    assert parse({}) == Outer()
    got = parse({"count": 5, "scale": 2, "inner": {"mode": "b"}, "items": [{}, {"size": [3, 4]}], "tags": [],
                 "extra": {"k": 1}, "either": 0.5})
    assert got == Outer(count=5, scale=2.0, inner=Inner(mode="b"), items=(Inner(), Inner(size=(3.0, 4.0))), tags=(),
                        extra={"k": 1}, either=0.5)
    assert isinstance(got.scale, float) and got.inner.size == (1.0, 2.0)  # the nested default is kept
    assert parse({"extra": None}).extra is None
    assert parse_dataclass(Outer, {"flag": True}) == Outer(flag=True)  # default: Outer(), source "<data>"


@pytest.mark.parametrize(
    "data, message",
    [
        ({"nmae": "y"}, "f.yaml: nmae: unknown key; expected one of name, count, scale, flag, inner, items, tags, extra, "
                        "either (got 'y')"),
        ({"inner": {"sise": 1}}, "f.yaml: inner.sise: unknown key; expected one of size, mode (got 1)"),
        ({"count": "3"}, "f.yaml: count: must be an integer (got '3')"),
        ({"count": True}, "f.yaml: count: must be an integer (got True)"),
        ({"count": 11}, "f.yaml: count: must be <= 10 (got 11)"),
        ({"scale": "big"}, "f.yaml: scale: must be a number (got 'big')"),
        ({"scale": float("nan")}, "f.yaml: scale: must be a number (got nan)"),
        ({"scale": -1}, "f.yaml: scale: must be >= 0.0 (got -1.0)"),
        ({"flag": "yes"}, "f.yaml: flag: must be true or false (got 'yes')"),
        ({"name": 5}, "f.yaml: name: must be a string (got 5)"),
        ({"inner": 1}, "f.yaml: inner: must be a mapping (got 1)"),
        ({"inner": {"size": [1]}}, "f.yaml: inner.size: must be a list of 2 numbers (got [1])"),
        ({"inner": {"size": [1, 0]}}, "f.yaml: inner.size[1]: must be > 0 (got 0.0)"),
        ({"inner": {"mode": "c"}}, "f.yaml: inner.mode: must be one of a, b (got 'c')"),
        ({"items": []}, "f.yaml: items: must be a non-empty list (got [])"),
        ({"items": [{}, {"mode": "z"}]}, "f.yaml: items[1].mode: must be one of a, b (got 'z')"),
        ({"tags": ["p", "r"]}, "f.yaml: tags[1]: must be one of p, q (got 'r')"),
        ({"tags": "p"}, "f.yaml: tags: must be a list (got 'p')"),
        ({"extra": [1]}, "f.yaml: extra: must be a mapping (got [1])"),
        ({"either": [1]}, "f.yaml: either: must be a string or a number (got [1])"),
    ],
)
def test_errors_name_file_key_and_value(data, message):
    with pytest.raises(SpecError) as e:
        parse(data)
    assert str(e.value) == message
    assert e.value.source == "f.yaml" and e.value.key == message.split(": ")[1]


def test_fail_and_parse_value():
    e = fail("a.yaml", "x.y", "must be odd", 2)
    assert isinstance(e, ValueError) and str(e) == "a.yaml: x.y: must be odd (got 2)"
    assert (e.source, e.key, e.reason, e.value) == ("a.yaml", "x.y", "must be odd", 2)
    assert parse_value(tuple[int, int], [1, 2], None, {}, "a.yaml", "k") == (1, 2)
    with pytest.raises(SpecError, match=r"^a\.yaml: <top>: must be a mapping \(got \[1\]\)$"):
        parse_dataclass(Outer, [1], None, "a.yaml")


@pytest.mark.parametrize(
    "text, key, line",
    [
        ("a: 1\nb: 2\na: 3\n", "a", 3),
        ("a:\n  b:\n    c: 1\n    c: 2\n", "c", 4),
        ("a: [{x: 1}, {y: 1, y: 2}]\n", "y", 1),
        ("base: &b {x: 1}\nd:\n  <<: *b\n  y: 1\n  y: 2\n", "y", 5),
    ],
)
def test_duplicate_keys_at_every_level(tmp_path, text, key, line):
    with pytest.raises(SpecError) as e:
        parse_yaml(text, "scene.yaml")
    assert str(e.value) == f"scene.yaml: duplicate key {key!r} (line {line})"
    p = tmp_path / "data.yaml"
    p.write_text(text)
    with pytest.raises(ValueError) as e:
        load_yaml(p)
    assert str(e.value) == f"{p}: duplicate key {key!r} (line {line})"


def test_yaml_values_as_safe_load(tmp_path):
    text = "base: &b {x: 1, y: [1, 2.5, true, null]}\nd:\n  <<: *b\n  x: 3\nalias: *b\n"
    want = {"base": {"x": 1, "y": [1, 2.5, True, None]}, "d": {"x": 3, "y": [1, 2.5, True, None]},
            "alias": {"x": 1, "y": [1, 2.5, True, None]}}
    assert parse_yaml(text, "s.yaml") == want  # a merged key may be overridden
    p = tmp_path / "data.yaml"
    p.write_text(text)
    assert load_yaml(p) == want
    assert parse_yaml("", "s.yaml") is None


def test_bad_yaml_and_missing_file(tmp_path):
    with pytest.raises(SpecError, match=r"^s\.yaml: not valid YAML at line 2: "):
        parse_yaml("a: [unclosed\n", "s.yaml")
    p = tmp_path / "bad.yaml"
    p.write_text("a: [unclosed\n")
    with pytest.raises(ValueError, match=r"bad\.yaml: invalid YAML"):
        load_yaml(p)
    with pytest.raises(ValueError, match=r"missing\.yaml: cannot read the file"):
        load_yaml(tmp_path / "missing.yaml")
