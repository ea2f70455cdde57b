"""Results of a sweep: one row per point, `results.csv` (every column, SI units as in the
summaries), `results.md` (the swept values and the chosen metrics, lengths in mm and angles in
deg, each failed point's cause) and one `plot_<metric>.png` per chosen numeric metric against
the first axis (a line per combination of the other axes; bars for categorical axes).

Without requested metrics the table shows the metrics the graph's nodes declare (the top-level
`metrics` of each point's summary.json), or the duration and node rates when none do.
"""

from __future__ import annotations

import csv
import itertools
import math
from typing import TYPE_CHECKING, Any

from rvdslam.runtime.sweep.summary import (
    declared_metrics,
    failure_cause,
    flatten_summary,
    read_json,
    resolve_column,
)
from rvdslam.runtime.sweep.values import label, numeric, slug_part

if TYPE_CHECKING:
    from rvdslam.runtime.sweep.grid import Sweep

ROW_KEYS = ("point", "status", "exit_code", "duration_s", "wall_s", "cause")  # after the axes
UNITS = {"_m": ("_mm", 1000.0), "_rad": ("_deg", 180.0 / math.pi)}  # suffix -> shown as


def shown(column: str) -> tuple[str, float]:
    """The name a column is shown under and the factor to its unit: `x_m` -> (`x_mm`, 1000)."""
    for suffix, (unit, factor) in UNITS.items():
        if column.endswith(suffix):
            return column[: -len(suffix)] + unit, factor
    return column, 1.0


def row(sweep: Sweep, point: Any) -> dict[str, Any]:
    """One point's row from what its folder holds now."""
    d = sweep.point_dir(point)
    summary = read_json(d / "summary.json")
    record = read_json(d / "point.json") or {}
    out: dict[str, Any] = {**point.values, "point": point.slug, "status": sweep.state(point)}
    out["exit_code"] = (summary or {}).get("exit_code", record.get("exit_code"))
    out["duration_s"] = (summary or {}).get("duration_s")
    out["wall_s"] = record.get("wall_s")
    done = out["status"] == "completed" or out["status"] in ("pending", "stale")
    out["cause"] = None if done else record.get("cause") or failure_cause(summary, d / "output.log")
    for k, v in flatten_summary(summary or {}).items():
        out[k if k not in out else f"{k}(summary)"] = v
    out["_declared"] = list(declared_metrics(summary or {}))
    return out


def rows(sweep: Sweep) -> list[dict[str, Any]]:
    return [row(sweep, p) for p in sweep.points()]


def columns(sweep: Sweep, rows: list[dict[str, Any]]) -> list[str]:
    cols = [*sweep.axes, *ROW_KEYS]
    for r in rows:
        cols += [k for k in r if k not in cols and not k.startswith("_")]
    return cols


def chosen_metrics(sweep: Sweep, rows: list[dict[str, Any]]) -> list[tuple[str, str | None]]:
    """(requested name, column) for the table and plots (column None: not found)."""
    cols = columns(sweep, rows)
    if sweep.metrics:
        return [(m, resolve_column(m, cols)) for m in sweep.metrics]
    declared = list(dict.fromkeys(c for r in rows for c in r["_declared"]))
    if declared:
        return [(c, c) for c in declared]
    rest = [c for c in cols if c not in sweep.axes and c not in ROW_KEYS]
    return [(c, c) for c in ["duration_s", *(c for c in rest if c.endswith(".rate_hz"))]]


def write_csv(sweep: Sweep, rows: list[dict[str, Any]]) -> None:
    cols = columns(sweep, rows)
    with open(sweep.out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: "" if r.get(k) is None else r.get(k) for k in cols})


def write_results(sweep: Sweep, plots: bool = True) -> list[dict[str, Any]]:
    """Write results.csv, results.md and (with `plots`) the plots; returns the rows."""
    table = rows(sweep)
    sweep.out.mkdir(parents=True, exist_ok=True)
    write_csv(sweep, table)
    chosen = chosen_metrics(sweep, table)
    (sweep.out / "results.md").write_text(markdown(sweep, table, chosen))
    if plots and (sweep.metrics or any(r["_declared"] for r in table)):  # not the fallback
        sweep.plots(table, chosen)
    return table


def cell(v: Any, factor: float = 1.0) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if numeric(v) and factor != 1.0:
        v = v * factor
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def markdown(sweep: Sweep, rows: list[dict[str, Any]], chosen: list[tuple[str, str | None]]) -> str:
    units = [shown(c or m) for m, c in chosen]
    first = ["point"] if sweep.show_point else []  # a search's rows: trial-NNNN, defaults
    heads = [shown(m)[0] for m, _ in chosen]
    head = [*first, *sweep.axes, "status", *heads]
    fixed = f" with {', '.join(f'`{o}`' for o in sweep.overrides)}" if sweep.overrides else ""
    lines = [
        f"Sweep `{sweep.name}` of `{sweep.graph}`{fixed}: {len(rows)} points.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * (len(head) - len(heads)) + "---:|" * len(heads),
    ]
    for r in rows:
        cells = [r["point"]] * len(first) + [label(r[k]) for k in sweep.axes] + [str(r["status"])]
        cells += [
            cell(r.get(c) if c else None, f) for (_, c), (_, f) in zip(chosen, units, strict=True)
        ]
        lines.append("| " + " | ".join(cells) + " |")
    missing = [m for m, c in chosen if c is None]
    if missing and any(r["status"] == "completed" for r in rows):
        lines += ["", "No column for: " + ", ".join(missing) + " (see results.csv)."]
    extra = sweep.markdown_extra(rows)
    lines += ["", *extra] if extra else []
    failed = [r for r in rows if r.get("cause")]
    if failed:
        lines += ["", "Failed points:", ""]
        lines += [f"- `{r['point']}` ({r['status']}): {r['cause']}" for r in failed]
    return "\n".join(lines) + "\n"


def _series(sweep: Sweep, rows: list[dict[str, Any]], col: str, factor: float):
    """(legend tag, y per value of the first axis) for each combination of the other axes."""
    xkey, others = sweep.axes[0], sweep.axes[1:]
    for combo in itertools.product(*(sweep.grid[k] for k in others)):
        sel = {k: label(v) for k, v in zip(others, combo, strict=True)}
        by_x = {
            label(r[xkey]): r.get(col)
            for r in rows
            if all(label(r[k]) == v for k, v in sel.items())
        }
        ys = [by_x.get(label(x)) for x in sweep.grid[xkey]]
        tag = ", ".join(f"{k.partition('.')[2]}={v}" for k, v in sel.items())
        yield tag, [y * factor if numeric(y) else math.nan for y in ys]


def plot(sweep: Sweep, rows: list[dict[str, Any]], chosen: list[tuple[str, str | None]]) -> list:
    """One PNG per chosen numeric metric against the first axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xkey = sweep.axes[0]
    xs = sweep.grid[xkey]
    numeric_x = all(numeric(x) for x in xs)
    written = []
    for name, col in chosen:
        if col is None or not any(numeric(r.get(col)) for r in rows):
            continue
        title, factor = shown(name)
        fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
        series = list(_series(sweep, rows, col, factor))
        width = 0.8 / len(series)
        for i, (tag, ys) in enumerate(series):
            if numeric_x:
                ax.plot(xs, ys, "o-", label=tag or None)
            else:  # categories: grouped bars, not lines between unrelated values
                pos = [j - 0.4 + width * (i + 0.5) for j in range(len(xs))]
                ax.bar(pos, ys, width * 0.9, label=tag or None)
        if not numeric_x:
            ax.set_xticks(range(len(xs)), [label(x) for x in xs])
        ax.set(xlabel=xkey, ylabel=title, title=f"{sweep.name}: {title}")
        ax.grid(True, alpha=0.3)
        if len(series) > 1:
            ax.legend(fontsize="small")
        fig.tight_layout()
        path = sweep.out / f"plot_{slug_part(name)}.png"
        fig.savefig(path)
        plt.close(fig)
        written.append(path)
    return written
