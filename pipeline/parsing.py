"""Strict reading of the project's data files: a YAML loader and a typed dataclass parser.

YAML
    PyYAML silently keeps the last of two equal keys in a mapping; a pose file with ``shoulder.L``
    written twice would lose one of them without a word. Both loaders here refuse duplicate keys at
    every nesting level (keys merged in with ``<<:`` may still be overridden, as YAML says):

    * :func:`load_yaml` (pose library, joint limits, robot.yaml, subject tables) reports every
      problem as one ``ValueError`` that names the file;
    * :func:`parse_yaml` (scene files, ``generate`` configs) reports it as a :class:`SpecError`.

    A duplicate key reads ``<file>: duplicate key 'human' (line 7)`` with either.

    Both are bounded, so a small hostile file cannot exhaust memory or the stack: at most
    :data:`MAX_YAML_BYTES` of UTF-8 text (:func:`read_text` reads no more), nesting at most
    :data:`MAX_YAML_DEPTH` levels deep (aliases included) and at most :data:`MAX_YAML_NODES` values
    once every alias is expanded (the "billion laughs" of anchors and aliases is refused before
    anything is constructed); a recursive alias is refused. Numbers in the usual scientific
    notation (``2e-2``, ``1e5``, ``1.5E+3``) are floats, as in YAML 1.2 (PyYAML's YAML 1.1 resolver
    reads them as strings).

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

    Values in messages are cut to :data:`MAX_VALUE_CHARS` characters (:func:`short_repr`), so an
    error never prints an unbounded value.
"""
from __future__ import annotations

import dataclasses
import math
import pathlib
import re
import types
import typing
import unicodedata
from typing import Any, Union

import yaml

__all__ = [
    "DuplicateKeyError",
    "SpecError",
    "MAX_YAML_BYTES",
    "MAX_YAML_DEPTH",
    "MAX_YAML_NODES",
    "YAMLLimitError",
    "as_number",
    "check_name",
    "fail",
    "field",
    "is_number",
    "load_yaml",
    "parse_dataclass",
    "parse_value",
    "parse_yaml",
    "read_text",
    "short_repr",
]

MAX_YAML_BYTES = 1 << 20       # a data file of this project is a few KiB
MAX_YAML_DEPTH = 64            # nesting levels, aliases expanded
MAX_YAML_NODES = 200_000       # values once every alias is expanded
MAX_VALUE_CHARS = 80           # a value in an error message
MAX_NAME_BYTES = 100           # a name used as a file name (UTF-8), leaving room for temporary suffixes


def short_repr(value: Any, limit: int = MAX_VALUE_CHARS) -> str:
    """``repr(value)`` cut to ``limit`` characters (``...`` at the end), computed without walking
    more of a large or recursive value than the cut shows."""
    out: list[str] = []
    budget = [limit + 1]

    class _Full(Exception):
        pass

    def emit(text: str) -> None:
        out.append(text)
        budget[0] -= len(text)
        if budget[0] <= 0:
            raise _Full

    def walk(v: Any, stack: tuple) -> None:
        if isinstance(v, (list, tuple, dict)):
            if id(v) in stack:
                emit("[...]" if isinstance(v, list) else "{...}" if isinstance(v, dict) else "(...)")
                return
            stack = stack + (id(v),)
            if isinstance(v, dict):
                emit("{")
                for i, (k, x) in enumerate(v.items()):
                    if i:
                        emit(", ")
                    walk(k, stack)
                    emit(": ")
                    walk(x, stack)
                emit("}")
            else:
                emit("[" if isinstance(v, list) else "(")
                for i, x in enumerate(v):
                    if i:
                        emit(", ")
                    walk(x, stack)
                emit("]" if isinstance(v, list) else ",)" if len(v) == 1 else ")")
        elif isinstance(v, str) and len(v) > limit:
            emit(repr(v[: limit + 1]))
        else:
            emit(repr(v))

    try:
        walk(value, ())
    except _Full:
        pass
    except RecursionError:  # pragma: no cover - bounded by the loader's depth
        out.append("...")
    text = "".join(out)
    return text if len(text) <= limit else text[: limit - 3] + "..."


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
        super().__init__(None, None, f"duplicate key {short_repr(key)} (line {self.line})", mark)


class YAMLLimitError(yaml.YAMLError):
    """A YAML text beyond the loader's bounds (size, nesting, expanded aliases, a recursive alias);
    ``problem`` is one line (with the line number where known)."""

    def __init__(self, problem: str, mark: yaml.Mark | None = None):
        self.problem = problem + (f" (line {mark.line + 1})" if mark is not None else "")
        self.problem_mark = None  # the line is in the problem already
        super().__init__(self.problem)


def _measure(root: yaml.Node) -> None:
    """Refuse a composed document whose expansion (every alias copied out) would exceed
    MAX_YAML_NODES values or MAX_YAML_DEPTH levels, or that refers to itself. Linear in the
    number of distinct nodes (each is measured once)."""
    sizes: dict[int, tuple[int, int]] = {}  # id -> (expanded values, height)
    active: set[int] = set()

    def visit(node: yaml.Node, depth: int) -> tuple[int, int]:
        key = id(node)
        if key in sizes:
            count, height = sizes[key]
        else:
            if key in active:
                raise YAMLLimitError("refused: a recursive alias (a value that contains itself)", node.start_mark)
            if depth > MAX_YAML_DEPTH:
                raise YAMLLimitError(f"refused: nested more than {MAX_YAML_DEPTH} levels deep", node.start_mark)
            active.add(key)
            if isinstance(node, yaml.SequenceNode):
                children = node.value
            elif isinstance(node, yaml.MappingNode):
                children = [n for pair in node.value for n in pair]
            else:
                children = []
            count, height = 1, 0
            for child in children:
                c, h = visit(child, depth + 1)
                count += c
                height = max(height, h + 1)
                if count > MAX_YAML_NODES:
                    raise YAMLLimitError(f"refused: its aliases expand to more than {MAX_YAML_NODES} values "
                                         f"(anchors and aliases nested like a 'billion laughs')", node.start_mark)
            active.discard(key)
            sizes[key] = (count, height)
        if depth + height > MAX_YAML_DEPTH:
            raise YAMLLimitError(f"refused: nested more than {MAX_YAML_DEPTH} levels deep (aliases expanded)",
                                 node.start_mark)
        return count, height

    visit(root, 0)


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
        self._depth = 0

    def compose_node(self, parent, index):  # bounded nesting (the composer recurses)
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                raise YAMLLimitError(f"refused: nested more than {MAX_YAML_DEPTH} levels deep",
                                     self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def get_single_data(self):
        node = self.get_single_node()
        if node is None:
            return None
        _measure(node)  # before anything is constructed
        return self.construct_document(node)

    def flatten_mapping(self, node: yaml.MappingNode) -> None:
        if node not in self._checked:
            self._checked.add(node)
            _check_duplicate_keys(self, node)
        super().flatten_mapping(node)


# YAML 1.2 floats PyYAML's 1.1 resolver reads as strings: 2e-2, 1e5, 1.0e5, 1.5E3 (a dot or an exponent
# sign is no longer needed); what the standard float resolver matches is matched by it first
_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"), list("-+0123456789"))


def _strict_load(text: str) -> Any:
    if len(text) > MAX_YAML_BYTES or len(text.encode("utf-8", "surrogatepass")) > MAX_YAML_BYTES:
        raise YAMLLimitError(f"refused: larger than {MAX_YAML_BYTES} bytes (got {len(text.encode('utf-8', 'surrogatepass'))})")
    return yaml.load(text, Loader=_StrictLoader)


def _one_line(text: Any, limit: int = 200) -> str:
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


def _yaml_problem(e: yaml.YAMLError) -> str:
    """PyYAML's report as one line: ``at line N: problem`` (``at character N``, ``at ?``)."""
    mark = getattr(e, "problem_mark", None)
    problem = getattr(e, "problem", None)
    if problem is None:  # e.g. a ReaderError: an unacceptable character
        problem = getattr(e, "reason", None) or str(e)
        pos = getattr(e, "position", None)
        where = f"character {pos}" if pos is not None else "?"
    else:
        where = f"line {mark.line + 1}" if mark is not None else "?"
    return _one_line(f"at {where}: {problem}")


def read_text(path: str | pathlib.Path, source: str | None = None) -> str:
    """The UTF-8 text of the data file ``path``, read with a bound: at most MAX_YAML_BYTES are
    read. Failures are one-line :class:`SpecError` naming ``source`` (default the path):
    ``cannot read the file (...)``, ``larger than ... bytes``, ``not UTF-8 text (byte 0xff at
    offset N)``."""
    source = str(path) if source is None else source
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_YAML_BYTES + 1)
    except OSError as e:
        raise SpecError(f"{source}: cannot read the file ({e.strerror or e})") from None
    if len(data) > MAX_YAML_BYTES:
        raise SpecError(f"{source}: refused: larger than {MAX_YAML_BYTES} bytes for a data file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SpecError(f"{source}: not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start}); "
                        f"save the file as UTF-8") from None


def load_yaml(path: pathlib.Path) -> Any:
    """Parse a YAML file (UTF-8), refusing duplicate keys; any failure is a ValueError naming the file:
    ``<path>: cannot read the file (...)``, ``<path>: duplicate key 'k' (line N)`` or
    ``<path>: invalid YAML at line N: <PyYAML's report>`` (all one line; ``<path>: refused: ...``
    beyond the loader's bounds, ``<path>: not UTF-8 text ...``)."""
    return _load_or_fail(read_text(path), path, ValueError, "invalid YAML")  # SpecError is a ValueError


def parse_yaml(text: str, source: str) -> Any:
    """Parse the YAML ``text`` of the file ``source``, refusing duplicate keys. Failures are one-line
    :class:`SpecError`: ``<source>: duplicate key 'k' (line N)`` or
    ``<source>: not valid YAML at line N: <problem>``; beyond the loader's bounds
    ``<source>: refused: ...``."""
    return _load_or_fail(text, source, SpecError, "not valid YAML")


def _load_or_fail(text: str, source, error: type[Exception], invalid: str) -> Any:
    """``_strict_load(text)``, every failure one ``error`` naming ``source``."""
    try:
        return _strict_load(text)
    except (DuplicateKeyError, YAMLLimitError) as e:
        raise error(f"{source}: {e.problem}") from None
    except yaml.YAMLError as e:
        raise error(f"{source}: {invalid} {_yaml_problem(e)}") from None


# ----------------------------------------------------------------------------------------------
# typed dataclasses


def fail(source: str, key: str, reason: str, value: Any) -> SpecError:
    """The error for a bad ``value`` at the dotted ``key`` path of the file ``source``:
    ``<source>: <key>: <reason> (got <value!r>)``, the value cut to MAX_VALUE_CHARS characters.
    Returned, not raised: ``raise fail(...)``."""
    return SpecError(f"{source}: {key}: {reason} (got {short_repr(value)})", source=source, key=key, reason=reason,
                     value=value)


def check_name(value: str, rule: str = "file") -> str | None:
    """Why the string ``value`` is not a valid name, or None. ``rule`` "file": a folder or file name
    (not empty, no control or invisible format characters, no ``/`` or ``\\``, not starting with
    ``.`` (hidden names are the writers' own temporary names), no surrounding spaces, at most
    MAX_NAME_BYTES bytes of UTF-8); "label": a name shown in files and messages (not empty, no
    control characters, at most 2 x MAX_NAME_BYTES bytes)."""
    if not value:
        return "must not be empty"
    try:
        size = len(value.encode("utf-8"))
    except UnicodeEncodeError:
        return "must be valid Unicode text (no lone surrogates)"
    bad = [c for c in value if unicodedata.category(c) in (("Cc", "Cf") if rule == "file" else ("Cc",))]
    if bad:
        return f"must not contain control characters (got {bad[0]!r})"
    limit = MAX_NAME_BYTES if rule == "file" else 2 * MAX_NAME_BYTES
    if size > limit:
        return f"must be at most {limit} bytes of UTF-8 (got {size})"
    if rule == "file":
        if "/" in value or "\\" in value:
            return "must be a plain file name: no '/' or '\\'"
        if value.startswith("."):
            return "must not start with '.' (hidden names are reserved for temporary files)"
        if value != value.strip():
            return "must not start or end with a space"
    return None


def field(default: Any = dataclasses.MISSING, *, factory: Any = None, lo: float | None = None,
          hi: float | None = None, choices: tuple | None = None, positive: bool = False,
          allow_empty: bool = False, name: str | None = None, increasing: bool = False, doc: str = "") -> Any:
    """A dataclass field with the checks :func:`parse_dataclass` applies to it.

    ``default`` or ``factory`` (a callable, for dataclass and other mutable defaults): the value
    when the key is absent (never checked). ``lo`` / ``hi``: inclusive bounds and ``positive``:
    ``> 0``, for numbers and every number of a tuple. ``choices``: the allowed strings (of a ``str``
    field or of every item of a ``tuple[str, ...]``). ``allow_empty``: a variable-length tuple may be
    an empty list. ``name``: a string is checked by :func:`check_name` with this rule ("file" or
    "label"). ``increasing``: a fixed-length tuple's numbers must increase strictly (a (min, max)
    pair). ``doc``: a short description (units)."""
    meta = {"lo": lo, "hi": hi, "choices": choices, "positive": positive, "allow_empty": allow_empty, "name": name,
            "increasing": increasing, "doc": doc}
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
        out = tuple(parse_value(a, v, None, meta, source, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
        if meta.get("increasing") and any(not b > a for a, b in zip(out, out[1:])):
            raise fail(source, key, "must increase (first < last: min < max)", list(value))
        return out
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
        if meta.get("name"):
            why = check_name(value, meta["name"])
            if why:
                raise fail(source, key, why, value)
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
