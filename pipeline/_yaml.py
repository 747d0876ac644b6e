"""Strict YAML reading shared by the data-file loaders (joint limits, pose library).

PyYAML silently keeps the last of two equal keys in a mapping; a pose file with ``shoulder.L``
written twice would lose one of them without a word. ``load_yaml`` refuses duplicate keys and
reports every problem as one ``ValueError`` that names the file.
"""
from __future__ import annotations

import math
import pathlib
from typing import Any

import yaml


class _StrictLoader(yaml.SafeLoader):
    pass


def _construct_mapping(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    loader.flatten_mapping(node)
    mapping: dict = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in mapping:
            line = key_node.start_mark.line + 1
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r} (line {line})", key_node.start_mark
            )
        mapping[key] = loader.construct_object(value_node, deep=deep)
    return mapping


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def load_yaml(path: pathlib.Path) -> Any:
    """Parse a YAML file, refusing duplicate keys; any failure is a ValueError naming the file."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ValueError(f"{path}: cannot read the file ({e.strerror or e})") from e
    try:
        return yaml.load(text, Loader=_StrictLoader)
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: invalid YAML: {e}") from e


def as_number(value: Any) -> float | None:
    """``value`` as a finite float, or None when it is not a real number (bools and strings are not)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    x = float(value)
    return x if math.isfinite(x) else None
