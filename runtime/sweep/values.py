"""Grid values: YAML text for `--set`, short labels for tables and folder names, `--grid` parsing."""

from __future__ import annotations

import re
from typing import Any, TypeGuard

import yaml


def yaml_value(value: Any) -> str:
    """A value as the YAML text `--set` parses back to the same value ('3' stays a string)."""
    text = yaml.safe_dump(value, default_flow_style=True, width=10_000).strip()
    return text[: -len("...")].strip() if text.endswith("...") else text


def label(value: Any) -> str:
    """A short readable form of a grid value, for tables, legends and folder names."""
    if isinstance(value, float):
        return f"{value:g}"
    return value if isinstance(value, str) else yaml_value(value)


def split_values(text: str) -> list[str]:
    """`a,b,[1,2]` -> ['a', 'b', '[1,2]']: commas inside brackets or braces do not split."""
    items, depth, cur = [], 0, ""
    for ch in text:
        depth += ch in "[{"
        depth -= ch in "]}"
        if ch == "," and depth == 0:
            items.append(cur)
            cur = ""
        else:
            cur += ch
    return [*items, cur]


def parse_values(raw: str) -> list[Any]:
    """`3,4,x` -> [3, 4, 'x']: each item as YAML, or as text when it is not valid YAML."""
    values = []
    for text in split_values(raw):
        try:
            values.append(yaml.safe_load(text) if text.strip() else "")
        except yaml.YAMLError:
            values.append(text)
    return values


def numeric(v: Any) -> TypeGuard[int | float]:
    """A real number (bools are not)."""
    return isinstance(v, int | float) and not isinstance(v, bool)


def slug_part(text: str) -> str:
    """`text` made safe for a folder or file name."""
    return re.sub(r"[^A-Za-z0-9._+=-]+", "_", text).strip("_") or "_"
