"""A run's `summary.json` as flat `node.key` figures, and the cause of a failed run in one line.

Columns: the node's entry in the summary's top-level `metrics` (what the graph's evaluating
nodes declare as their results; the default table shows these), its `rate_hz` (messages per
second of the run: in lossless mode the pipeline's throughput), `busy_hz` (`in / busy_s`: its
own speed, though in lossless mode it includes time blocked sending downstream), `drops`,
`in`, `out`, `busy_s`, and every numeric value under its `summary` (nested keys joined by
dots); `rss_peak_mb` is the largest peak memory of the run's processes.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from rvdslam.runtime.sweep.values import numeric

NODE_FIGURES = ("rate_hz", "drops", "in", "out", "busy_s")


def read_json(path: Path) -> dict[str, Any] | None:
    """A JSON object from a file (a summary.json, a point.json), or None if missing or bad."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _leaves(d: dict[str, Any], prefix: str, out: dict[str, Any], depth: int = 5) -> None:
    for k, v in d.items():
        key = f"{prefix}.{k}"
        if isinstance(v, dict) and depth > 1:
            _leaves(v, key, out, depth - 1)
        elif (v is None or numeric(v)) and key not in out:
            out[key] = v


def declared_metrics(summary: dict[str, Any]) -> dict[str, Any]:
    """The figures of the summary's top-level `metrics` section, as `node.key` columns."""
    out: dict[str, Any] = {}
    for node, m in (summary.get("metrics") or {}).items():
        if isinstance(m, dict):
            _leaves(m, node, out)
    return out


def flatten_summary(summary: dict[str, Any]) -> dict[str, Any]:
    """Figures of a run's summary.json as `node.key` columns (numbers, or None if not computed)."""
    out = declared_metrics(summary)
    for node, entry in (summary.get("nodes") or {}).items():
        if not isinstance(entry, dict):
            continue
        for k in NODE_FIGURES:
            if numeric(entry.get(k)):
                out.setdefault(f"{node}.{k}", entry[k])
        busy, n = entry.get("busy_s"), entry.get("in")
        if numeric(busy) and numeric(n) and busy > 0 and n > 0:
            out.setdefault(f"{node}.busy_hz", round(n / busy, 3))
        if isinstance(entry.get("summary"), dict):
            _leaves(entry["summary"], node, out)
    peaks = [p.get("rss_peak_mb") for p in (summary.get("processes") or {}).values()]
    peaks = [p for p in peaks if numeric(p)]
    if peaks:
        out["rss_peak_mb"] = max(peaks)
    return out


def resolve_column(name: str, columns: Iterable[str]) -> str | None:
    """The column a requested metric names: itself, or the one `node.<...>.leaf` column
    (e.g. `eval.ate_rmse_m` -> `eval.headline.ate_rmse_m`)."""
    columns = list(columns)
    if name in columns:
        return name
    node, _, leaf = name.partition(".")
    found = [c for c in columns if c.startswith(node + ".") and c.endswith("." + leaf)]
    if not found:
        return None
    found.sort(key=lambda c: (c.count("."), c))
    return found[0]


def last_line(path: Path, limit: int = 200) -> str | None:
    """The last non-blank line of a text file (e.g. a traceback's error line), or None."""
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return None
    line = next((x.strip() for x in reversed(lines) if x.strip()), None)
    return line if line is None or len(line) <= limit else line[: limit - 3] + "..."


def failure_cause(summary: dict[str, Any] | None, log: Path) -> str | None:
    """Why a run failed, in one line: its last recorded failure (`node 'x' failed:` and the
    error's last line, e.g. `ValueError: ...`), else its log's last line."""
    failures = (summary or {}).get("failures") or []
    for f in reversed(failures):
        if isinstance(f, dict) and f.get("message"):
            lines = [x.strip() for x in str(f["message"]).strip().splitlines() if x.strip()]
            return lines[0] if len(lines) == 1 else f"{lines[0].rstrip(':')}: {lines[-1]}"
    return last_line(log)
