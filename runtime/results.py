"""The table printed at the end of a run: every node's headline metrics and every node's rate.

The runtime knows no metric by name: a node's `summary()["metrics"]` (lifted into
summary.json's `metrics`) is shown as it is, with units read from the key's suffix - `_m` in
mm, `_deg` in deg, `_s` in s, `_hz` in Hz, `fraction`/`completeness` in percent.
"""

from __future__ import annotations

import math
from typing import Any

UNITS = (  # key suffix -> (scale, unit, decimals), first match wins
    ("_m", 1000.0, "mm", 2),
    ("_deg", 1.0, "deg", 3),
    ("_s", 1.0, "s", 2),
    ("_hz", 1.0, "Hz", 1),
    ("fraction", 100.0, "%", 1),
    ("completeness", 100.0, "%", 1),
    ("precision", 100.0, "%", 1),
    ("fscore", 100.0, "%", 1),
)


def label_and_value(key: str, value: Any) -> tuple[str, str]:
    """`('ate_rmse_m', 0.0123)` -> `('ate rmse', '12.30 mm')`; None or NaN -> '-'."""
    suffix, scale, unit, decimals = next((u for u in UNITS if key.endswith(u[0])), ("", 1.0, "", 3))
    name = key[: -len(suffix)] if suffix.startswith("_") else key
    name = name.replace("_", " ")
    if isinstance(value, bool) or not isinstance(value, int | float):
        return name, "-" if value is None else str(value)
    if not math.isfinite(value):
        return name, "-"
    return name, f"{value * scale:.{decimals}f} {unit}".rstrip()


def metrics_table(summary: dict[str, Any], columns: int = 2) -> str:
    """The metrics of each node that reported some, then a line of per-node rates."""
    lines: list[str] = []
    for node, figures in (summary.get("metrics") or {}).items():
        if not isinstance(figures, dict) or not figures:
            continue
        cells = [label_and_value(k, v) for k, v in figures.items()]
        lines.append(f"metrics of {node}:")
        for i in range(0, len(cells), columns):
            row = cells[i : i + columns]
            lines.append("  " + "   ".join(f"{n:<24}{v:>12}" for n, v in row))
    rates = [
        f"{name} {n['rate_hz']:.1f} Hz"
        for name, n in (summary.get("nodes") or {}).items()
        if isinstance(n.get("rate_hz"), int | float)
    ]
    if rates:
        lines.append("rates: " + ", ".join(rates))
    return "\n".join(lines) + ("\n" if lines else "")
