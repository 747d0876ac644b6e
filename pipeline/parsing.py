"""Strict reading of the project's data files: a YAML loader and a typed dataclass parser.

YAML
    PyYAML silently keeps the last of two equal keys in a mapping; a pose file with ``shoulder.L``
    written twice would lose one of them without a word. Both loaders here refuse duplicate keys at
    every nesting level (keys merged in with ``<<:`` may still be overridden, as YAML says):

    * :func:`load_yaml` (pose library, joint limits, robot.yaml, subject tables) reports every
      problem as one ``ValueError`` that names the file;
    * :func:`parse_yaml` (scene files, ``generate`` configs) reports it as a :class:`SpecError`.

    A duplicate key reads ``<file>: duplicate key 'human' (line 7)`` with either.

Typed dataclasses
    A file format is a tree of frozen dataclasses whose fields are declared with :func:`field`
    (default, bounds, choices). :func:`parse_dataclass` merges a mapping (as loaded from YAML) over
    a default instance, checking every key and value; a bad one raises :class:`SpecError` whose
    message is one line naming the file, the key path and the value::

        scene.yaml: human.support: must be one of floor, chair, bed (got 'sofa')

    Supported field types: ``float`` (finite numbers, ints accepted), ``int`` (not bool),
    ``bool``, ``str``, ``dict`` (any mapping, copied), ``typing.Any`` (kept as it is), ``None``
    (YAML ``null``, for ``Optional[...]``), nested dataclasses (a mapping merged over the
    default's value), fixed-length tuples ``tuple[float, float]`` (a list of that length),
    variable-length tuples ``tuple[X, ...]`` (a list; non-empty unless ``allow_empty``) and
    ``Union[...]`` of those (the first type that fits wins; ``Optional[X]`` accepts ``null`` and
    otherwise reports X's own error).
"""
from __future__ import annotations

import dataclasses
import math
import pathlib
import types
import typing
from typing import Any, Union

import yaml

__all__ = [
    "DuplicateKeyError",
    "SpecError",
    "as_number",
    "fail",
    "field",
    "is_number",
    "load_yaml",
    "parse_dataclass",
    "parse_value",
    "parse_yaml",
]


# ----------------------------------------------------------------------------------------------
# errors


class SpecError(ValueError):
    """A bad data file (scene, generate config, ...): the message names the file, the key and the
    value. Errors made by :func:`fail` also carry them as ``source``, ``key``, ``reason`` and
    ``value`` (``None`` for errors made from a message alone)."""

    def __init__(self, message: str, *, source: str | None = None, key: str | None = None,
                 reason: str | None = None, value: Any = None):
        super().__init__(message)
        self.source, self.key, self.reason, self.value = source, key, reason, value


# ----------------------------------------------------------------------------------------------
# strict YAML


class DuplicateKeyError(yaml.constructor.ConstructorError):
    """A mapping (at any depth) names the same key twice. ``key``: the key, ``line``: 1-based line
    of its second occurrence; ``problem`` reads ``duplicate key 'k' (line N)``."""

    def __init__(self, key: Any, mark: yaml.Mark):
        self.key = key
        self.line = mark.line + 1
        super().__init__(None, None, f"duplicate key {key!r} (line {self.line})", mark)


def _check_duplicate_keys(loader: yaml.SafeLoader, node: yaml.MappingNode) -> None:
    seen: set = set()
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: *base`: its keys may be overridden
            continue
        key = loader.construct_object(key_node, deep=True)
        try:
            duplicate = key in seen
        except TypeError:  # an unhashable key: the SafeLoader reports it
            continue
        if duplicate:
            raise DuplicateKeyError(key, key_node.start_mark)
        seen.add(key)


class _StrictLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` (same values) that raises :class:`DuplicateKeyError`.

    Every mapping is flattened (``<<:`` merges resolved) before it is constructed, and a merge
    source is flattened before the mapping it is merged into; the check runs on a mapping's own
    keys at its first flattening, before merged keys are mixed in."""

    def __init__(self, stream: Any):
        super().__init__(stream)
        self._checked: set = set()

    def flatten_mapping(self, node: yaml.MappingNode) -> None:
        if node not in self._checked:
            self._checked.add(node)
            _check_duplicate_keys(self, node)
        super().flatten_mapping(node)


def _strict_load(text: str) -> Any:
    return yaml.load(text, Loader=_StrictLoader)


def load_yaml(path: pathlib.Path) -> Any:
    """Parse a YAML file (UTF-8), refusing duplicate keys; any failure is a ValueError naming the file:
    ``<path>: cannot read the file (...)``, ``<path>: duplicate key 'k' (line N)`` or
    ``<path>: invalid YAML: <PyYAML's report>``."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ValueError(f"{path}: cannot read the file ({e.strerror or e})") from e
    try:
        return _strict_load(text)
    except DuplicateKeyError as e:
        raise ValueError(f"{path}: {e.problem}") from e
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: invalid YAML: {e}") from e


def parse_yaml(text: str, source: str) -> Any:
    """Parse the YAML ``text`` of the file ``source``, refusing duplicate keys. Failures are one-line
    :class:`SpecError`: ``<source>: duplicate key 'k' (line N)`` or
    ``<source>: not valid YAML at line N: <problem>``."""
    try:
        return _strict_load(text)
    except DuplicateKeyError as e:
        raise SpecError(f"{source}: {e.problem}") from None
    except yaml.YAMLError as e:
        line = getattr(getattr(e, "problem_mark", None), "line", None)
        where = f"line {line + 1}" if line is not None else "?"
        raise SpecError(f"{source}: not valid YAML at {where}: {getattr(e, 'problem', e)}") from None


# ----------------------------------------------------------------------------------------------
# typed dataclasses


def fail(source: str, key: str, reason: str, value: Any) -> SpecError:
    """The error for a bad ``value`` at the dotted ``key`` path of the file ``source``:
    ``<source>: <key>: <reason> (got <value!r>)``. Returned, not raised: ``raise fail(...)``."""
    return SpecError(f"{source}: {key}: {reason} (got {value!r})", source=source, key=key, reason=reason, value=value)


def field(default: Any = dataclasses.MISSING, *, factory: Any = None, lo: float | None = None,
          hi: float | None = None, choices: tuple | None = None, positive: bool = False,
          allow_empty: bool = False, doc: str = "") -> Any:
    """A dataclass field with the checks :func:`parse_dataclass` applies to it.

    ``default`` or ``factory`` (a callable, for dataclass and other mutable defaults): the value
    when the key is absent (never checked). ``lo`` / ``hi``: inclusive bounds and ``positive``:
    ``> 0``, for numbers and every number of a tuple. ``choices``: the allowed strings (of a ``str``
    field or of every item of a ``tuple[str, ...]``). ``allow_empty``: a variable-length tuple may be
    an empty list. ``doc``: a short description (units)."""
    meta = {"lo": lo, "hi": hi, "choices": choices, "positive": positive, "allow_empty": allow_empty, "doc": doc}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def is_number(value: Any) -> bool:
    """Whether ``value`` is a finite real number (bools are not)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(float(value))


def as_number(value: Any) -> float | None:
    """``value`` as a finite float, or None when it is not a real number (bools and strings are not)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    x = float(value)
    return x if math.isfinite(x) else None


def _check_range(v: float, meta: dict, source: str, key: str) -> None:
    if meta.get("positive") and not v > 0:
        raise fail(source, key, "must be > 0", v)
    if meta.get("lo") is not None and v < meta["lo"]:
        raise fail(source, key, f"must be >= {meta['lo']}", v)
    if meta.get("hi") is not None and v > meta["hi"]:
        raise fail(source, key, f"must be <= {meta['hi']}", v)


def _is_variadic(tp: Any) -> bool:
    args = typing.get_args(tp)
    return typing.get_origin(tp) is tuple and len(args) == 2 and args[1] is Ellipsis


def _type_name(tp: Any) -> str:
    if _is_variadic(tp):
        return "a list"
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        kind = "strings" if all(a is str for a in args) else "numbers"
        return f"a list of {len(args)} {kind}"
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    names = {str: "a string", float: "a number", int: "an integer", dict: "a mapping", bool: "true or false",
             type(None): "null"}
    return names.get(tp, str(tp))


def parse_value(tp: Any, value: Any, default: Any, meta: dict, source: str, key: str) -> Any:
    """``value`` (as loaded from YAML) checked and converted to the field type ``tp``.

    ``default``: the current value a nested dataclass's mapping is merged over; ``meta``: the
    field's checks (``dict(f.metadata)`` of a :func:`field`, or ``{}``); ``source``, ``key``: the
    file and the dotted key path, for the error. Raises :class:`SpecError`."""
    origin = typing.get_origin(tp)
    if tp is Any:
        return value
    if tp is type(None):
        if value is not None:
            raise fail(source, key, "must be null", value)
        return None
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise fail(source, key, "must be a mapping", value)
        return parse_dataclass(tp, value, default, source, key)
    if origin in (Union, types.UnionType):
        options = [o for o in typing.get_args(tp) if o is not type(None)]
        if value is None and len(options) < len(typing.get_args(tp)):
            return None
        if len(options) == 1:  # Optional[X]: X's own (more precise) error
            return parse_value(options[0], value, default, meta, source, key)
        for option in options:
            try:
                return parse_value(option, value, default, meta, source, key)
            except SpecError:
                pass
        names = " or ".join(_type_name(o) for o in typing.get_args(tp))
        raise fail(source, key, f"must be {names}", value)
    if origin is tuple:
        args = typing.get_args(tp)
        if _is_variadic(tp):  # a list of any length, e.g. the scene's views
            if not isinstance(value, list) or not (value or meta.get("allow_empty")):
                raise fail(source, key, "must be a list" if meta.get("allow_empty") else "must be a non-empty list", value)
            item_tp = args[0]
            item_default = item_tp() if dataclasses.is_dataclass(item_tp) else None
            return tuple(parse_value(item_tp, v, item_default, meta, source, f"{key}[{i}]") for i, v in enumerate(value))
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise fail(source, key, f"must be {_type_name(tp)}", value)
        return tuple(parse_value(a, v, None, meta, source, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if tp is float:
        if not is_number(value):
            raise fail(source, key, "must be a number", value)
        _check_range(float(value), meta, source, key)
        return float(value)
    if tp is int:
        if not (isinstance(value, int) and not isinstance(value, bool)):
            raise fail(source, key, "must be an integer", value)
        _check_range(value, meta, source, key)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise fail(source, key, "must be true or false", value)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise fail(source, key, "must be a string", value)
        if meta.get("choices") and value not in meta["choices"]:
            raise fail(source, key, f"must be one of {', '.join(meta['choices'])}", value)
        return value
    if tp is dict:
        if not isinstance(value, dict):
            raise fail(source, key, "must be a mapping", value)
        return dict(value)
    raise TypeError(f"unsupported field type {tp!r}")


def parse_dataclass(cls: type, data: Any, default: Any = None, source: str = "<data>", path: str = "") -> Any:
    """The dataclass ``cls`` from the mapping ``data`` merged over ``default`` (``None``: ``cls()``).

    Keys not in ``data`` keep the default's value; a key that is not a field of ``cls`` is an
    error (``<source>: <path>.<key>: unknown key; expected one of ...``); every given value is
    checked by :func:`parse_value` against the field's type and :func:`field` checks; nested
    dataclasses are merged the same way. ``path``: the dotted key path of ``data`` in the file
    (``""`` at the top). Raises :class:`SpecError`."""
    if default is None:
        default = cls()
    if not isinstance(data, dict):
        raise fail(source, path or "<top>", "must be a mapping", data)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            where = f"{path}.{key}" if path else str(key)
            raise fail(source, where, f"unknown key; expected one of {', '.join(fields)}", data[key])
    values = {}
    for name, f in fields.items():
        base = getattr(default, name)
        if name in data:
            where = f"{path}.{name}" if path else name
            values[name] = parse_value(hints[name], data[name], base, dict(f.metadata), source, where)
        else:
            values[name] = base
    return cls(**values)
