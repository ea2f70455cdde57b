"""The run report as one picture: trajectory against ground truth, errors over time, node rates,
and the final mesh coloured by its distance to the target.

Pure drawing from arrays (matplotlib, no display needed): the `report` sink collects what it
draws from the run's messages; `bench/figures_report.py` redraws a run folder's for the README.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rvdslam.nodes.lib import metrics
from rvdslam.runtime.results import label_and_value

if TYPE_CHECKING:
    import matplotlib.pyplot as plt

ERROR_CAP_M = 0.02  # the mesh colour scale ends here: errors above 2 cm are all dark red


@dataclass
class ReportData:
    """Everything the report draws; gt, est: (N,4,4) associated poses, est already aligned."""

    title: str
    stamps: np.ndarray
    gt: np.ndarray
    est: np.ndarray
    rates: dict[str, tuple[list[float], list[float]]] = field(default_factory=dict)
    mesh_points: np.ndarray | None = None  # (M,3) in the gt frame
    mesh_errors: np.ndarray | None = None  # (M,) distance to the target [m]
    headline: dict[str, float | None] = field(default_factory=dict)


def errors_since_start(gt: np.ndarray, est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation [m] and rotation [deg] error of the motion from the first pose to each pose.

    Needs no alignment, so it is meaningful on short arcs too (where the rotation of an ATE
    alignment of nearly collinear positions is not: measured 116 deg on a 3 deg arc).
    """
    pairs = np.stack([np.zeros(len(gt), dtype=int), np.arange(len(gt))], axis=1)
    return metrics.relative_errors(gt, est, pairs)


def aligned(gt: np.ndarray, est: np.ndarray, how: metrics.Alignment = "se3") -> np.ndarray:
    """The estimate aligned to ground truth as the evaluator does for ATE."""
    if len(gt) < 3 and how in ("se3", "sim3"):
        how = "origin"  # Umeyama needs three positions
    return metrics.align(gt, est, how).apply(est)


def _trajectory(ax: plt.Axes, d: ReportData, i: int, j: int, names: str) -> None:
    for poses, style, label in ((d.gt, "k--", "ground truth"), (d.est, "C0-", "estimate")):
        ax.plot(poses[:, :3, 3][:, i], poses[:, :3, 3][:, j], style, lw=1.2, label=label)
    ax.plot(*d.gt[0, [i, j], 3], "go", ms=5, label="start")
    ax.set_xlabel(f"{names[0]} [m]")
    ax.set_ylabel(f"{names[1]} [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"trajectory, {names[0]}-{names[1]} view")
    ax.grid(alpha=0.3)


def _errors(ax: plt.Axes, d: ReportData) -> None:
    trans, rot = errors_since_start(d.gt, d.est)
    t = d.stamps - d.stamps[0]
    ax.plot(t, 1000 * trans, "C0-", lw=1.2)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("translation error [mm]", color="C0")
    twin = ax.twinx()
    twin.plot(t, rot, "C3-", lw=1.0)
    twin.set_ylabel("rotation error [deg]", color="C3")
    ax.set_title("error of the motion since the first frame")
    ax.grid(alpha=0.3)


def _rates(ax: plt.Axes, d: ReportData) -> None:
    for name, (t, hz) in d.rates.items():
        if t:
            t0 = min(min(v[0]) for v in d.rates.values() if v[0])
            ax.plot(np.array(t) - t0, hz, lw=1.0, label=name)
    ax.set_xlabel("wall time [s]")
    ax.set_ylabel("rate [Hz]")
    ax.set_title("per-node rates")
    if d.rates:
        ax.legend(fontsize=7, ncol=2)
    else:
        ax.text(0.5, 0.5, "no telemetry input", ha="center", transform=ax.transAxes)
    ax.grid(alpha=0.3)


def _mesh(fig: plt.Figure, pos: int, d: ReportData) -> None:
    ax = fig.add_subplot(2, 3, pos, projection="3d")
    if d.mesh_points is None or d.mesh_errors is None or len(d.mesh_points) == 0:
        ax.set_title("final mesh: none, or no target mesh")
        return
    p, e = d.mesh_points, np.minimum(d.mesh_errors, ERROR_CAP_M)
    art = ax.scatter(p[:, 0], p[:, 1], p[:, 2], c=1000 * e, s=0.5, cmap="turbo", vmin=0)
    fig.colorbar(art, ax=ax, shrink=0.6, label="distance to target [mm]")
    ax.set_title(f"final mesh by error (median {1000 * np.median(d.mesh_errors):.1f} mm)")
    ax.set_box_aspect(np.ptp(p, axis=0) + 1e-9)
    ax.set_axis_off()


def _headline(ax: plt.Axes, d: ReportData) -> None:
    ax.set_axis_off()
    cells = [label_and_value(k, v) for k, v in d.headline.items() if v is not None]
    text = "\n".join(f"{name:<24}{value:>12}" for name, value in cells)
    ax.text(0, 1, text or "no metrics", va="top", family="monospace", fontsize=9)
    ax.set_title("headline metrics")


def _pyplot() -> Any:
    """matplotlib.pyplot on the file-only backend, imported when a report is drawn.

    At module level it cost `rvdslam check` 1.7 s (python -X importtime): the report node's
    module is imported to validate any graph that names it.
    """
    import matplotlib

    matplotlib.use("Agg")  # files only: never open a window, works without a display
    import matplotlib.pyplot

    return matplotlib.pyplot


def draw(d: ReportData, path: Path) -> Path:
    """Write the six-panel report to `path` (PNG) and return it."""
    plt = _pyplot()
    fig = plt.figure(figsize=(16, 9), dpi=100)
    fig.suptitle(d.title)
    if len(d.gt):
        _trajectory(fig.add_subplot(2, 3, 1), d, 0, 1, "xy")
        _trajectory(fig.add_subplot(2, 3, 2), d, 0, 2, "xz")
        _errors(fig.add_subplot(2, 3, 4), d)
        fig.axes[0].legend(fontsize=8)
    else:
        fig.add_subplot(2, 3, 1).text(0.1, 0.5, "no ground truth: no trajectory plots")
    _mesh(fig, 3, d)
    _rates(fig.add_subplot(2, 3, 5), d)
    _headline(fig.add_subplot(2, 3, 6), d)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
