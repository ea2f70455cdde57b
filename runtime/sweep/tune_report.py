"""What a search shows besides the sweep's tables: the best params against the defaults (as a
ready `--set` line and `best.json`), the objective per trial, and Optuna's param importances."""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Any

from rvdslam.runtime.sweep.point import write_json
from rvdslam.runtime.sweep.report import cell, shown

if TYPE_CHECKING:
    from pathlib import Path

    from rvdslam.runtime.sweep.tune import Tune


def best(tune: Tune) -> dict[str, Any] | None:
    """The best trial so far with the defaults' value, or None before the first completes."""
    from rvdslam.runtime.sweep.tune import set_line

    done = [t for t in tune.finished() if t.value is not None]
    if not done:
        return None
    pick = min if tune.direction == "minimize" else max
    trial = pick(done, key=lambda t: t.value)
    return {
        "trial": f"trial-{trial.number:04d}",
        "metric": tune.metric,
        "value": trial.value,
        "defaults_value": tune.value(tune.points()[0]),
        "params": trial.params,
        "command": set_line(tune, trial.params),
        "trials_finished": len(tune.finished()),
    }


def best_lines(tune: Tune, rows: list[dict[str, Any]]) -> list[str]:
    """Markdown lines naming the best trial; writes best.json beside results.md."""
    b = best(tune)
    if b is None:
        return ["No trial has completed yet."]
    write_json(tune.out / "best.json", b)
    name, factor = shown(tune.metric)
    return [
        f"Best of {b['trials_finished']} trials ({tune.direction}): `{b['trial']}`, "
        f"{name} = {cell(b['value'], factor)} (defaults: {cell(b['defaults_value'], factor)}).",
        "",
        "    " + b["command"],
    ]


def plot_trials(tune: Tune, rows: list[dict[str, Any]]) -> Path | None:
    """The objective of every trial, the best so far, and the defaults as a line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    name, factor = shown(tune.metric)
    trials = sorted((t.number, t.value) for t in tune.finished() if t.value is not None)
    if not trials:
        return None
    xs, ys = [n for n, _ in trials], [v * factor for _, v in trials]
    pick = min if tune.direction == "minimize" else max
    running = [pick(ys[: i + 1]) for i in range(len(ys))]
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
    ax.plot(xs, ys, "o", label="trial")
    ax.step(xs, running, where="post", label="best so far")
    base = tune.value(tune.points()[0])
    if base is not None and math.isfinite(base):
        ax.axhline(base * factor, color="grey", linestyle="--", label="defaults")
    ax.set(xlabel="trial", ylabel=name, title=f"{tune.name}: {name}")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    fig.tight_layout()
    path = tune.out / "plot_trials.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_importance(tune: Tune) -> Path | None:
    """Optuna's param importances (fANOVA) as a bar chart; None with too few trials."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna

    if sum(t.value is not None for t in tune.finished()) < 2:
        return None
    try:
        imp = optuna.importance.get_param_importances(tune.study)
    except (RuntimeError, ValueError):  # e.g. every trial with the same params
        return None
    (tune.out / "importance.json").write_text(json.dumps(imp, indent=2))
    fig, ax = plt.subplots(figsize=(6.4, 1.2 + 0.5 * len(imp)), dpi=100)
    keys = list(imp)[::-1]
    ax.barh(keys, [imp[k] for k in keys])
    ax.set(xlabel=f"importance for {tune.metric}", title=f"{tune.name}: param importances")
    fig.tight_layout()
    path = tune.out / "plot_importance.png"
    fig.savefig(path)
    plt.close(fig)
    return path
