"""The spin-rate limit per target and tracker (issue 12 Build 7, the thesis's open question).

    .venv/bin/python bench/spin_limits.py                          # the whole study, 192 runs
    .venv/bin/python bench/spin_limits.py --targets geo --rates 10,60,180

It runs `graphs/sweep_spin_rate.yaml` through `rvdslam sweep` (the default graph over the same
60 deg arc at each rate, the trackers' plausibility gate opened; resumable: a rerun with the
same options only runs what is missing), then prints per target and tracker the highest spin
rate that still tracks - ATE RMSE under 10 mm with under 5 % of frames lost - as figure lines
and a Markdown table (with the per-frame rotation error there), and plots ATE against spin
rate, one panel per target (`--plot`). An earlier criterion also asked the per-frame rotation
error to stay under a tenth of the per-frame motion: at 10 deg/s that is 0.067 deg, below the
0.05-0.09 deg per-frame noise of trackers that hold 2-3 mm ATE there (geo, model_tracker 0.076
deg at 3.2 mm), so it failed good trackers at slow spins and said nothing about the limit.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as `python bench/...`
from bench.figures import REPO, figure  # noqa: E402
from bench.targets import sweep  # noqa: E402

SWEEP = REPO / "graphs" / "sweep_spin_rate.yaml"
ATE_MAX_M = 0.010  # 0.5 % of the 2 m range
LOST_MAX = 0.05


def points(out: Path) -> list[dict[str, Any]]:
    """One row per finished point: target, tracker, rate and its headline (None if it failed)."""
    rows = []
    for point in sorted((out / "points").glob("*/point.json")):
        v = json.loads(point.read_text())["values"]
        metrics = point.parent / "metrics.json"
        head = json.loads(metrics.read_text())["headline"] if metrics.is_file() else None
        rows.append({"target": v["camera.target"], "tracker": v["tracker.type"],
                     "dps": float(v["camera.spin_rate_dps"]), "headline": head})  # fmt: skip
    return rows


def tracks(row: dict[str, Any]) -> bool:
    """The study's criterion: accurate over the arc, few frames lost."""
    h = row["headline"]
    if h is None or h["ate_rmse_m"] is None:
        return False
    return bool(h["ate_rmse_m"] < ATE_MAX_M and h["lost_fraction"] < LOST_MAX)


def limits(rows: list[dict[str, Any]]) -> dict[tuple[str, str], tuple[float | None, list[float]]]:
    """Per (target, tracker): the highest rate that tracks (None: none), and every rate that
    does not. A failure below the highest tracked rate is drift over the many frames of a slow
    spin, not the spin's speed (the same arc in more, smaller steps)."""
    out: dict[tuple[str, str], tuple[float | None, list[float]]] = {}
    for key in sorted({(r["target"], r["tracker"]) for r in rows}):
        mine = sorted((r for r in rows if (r["target"], r["tracker"]) == key),
                      key=lambda r: r["dps"])  # fmt: skip
        good = [r["dps"] for r in mine if tracks(r)]
        out[key] = (good[-1] if good else None, [r["dps"] for r in mine if not tracks(r)])
    return out


def table(rows: list[dict[str, Any]], found: dict) -> str:
    """Markdown: a row per target, a column per tracker: the limit, ATE and per-frame rotation
    error there, and the rates that failed."""
    trackers = sorted({r["tracker"] for r in rows})
    lines = ["| target | " + " | ".join(trackers) + " |", "|---" * (len(trackers) + 1) + "|"]
    for target in sorted({r["target"] for r in rows}):
        cells = []
        for trk in trackers:
            best, failed = found.get((target, trk), (None, []))
            fails = ", ".join(f"{f:g}" for f in failed)
            if best is None:
                cells.append(f"none (fails at {fails})" if failed else "-")
                continue
            h = next(r["headline"] for r in rows
                     if (r["target"], r["tracker"], r["dps"]) == (target, trk, best))  # fmt: skip
            cells.append(f"**{best:g}** ({h['ate_rmse_m'] * 1e3:.1f} mm, "
                         f"{h['rpe_frame_rot_rmse_deg']:.2f} deg/frame"
                         f"{'; fails at ' + fails if failed else ''})")  # fmt: skip
        lines.append(f"| {target} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """ATE against spin rate, a panel per target, a line per tracker (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    targets = sorted({r["target"] for r in rows})
    cols = min(3, len(targets))
    fig, axes = plt.subplots(math.ceil(len(targets) / cols), cols, figsize=(4.2 * cols, 3.4 * math.ceil(len(targets) / cols)), squeeze=False)  # fmt: skip
    for ax, target in zip(axes.flat, targets, strict=False):
        for trk in sorted({r["tracker"] for r in rows}):
            pts = sorted((r["dps"], r["headline"]["ate_rmse_m"] * 1e3) for r in rows
                         if r["target"] == target and r["tracker"] == trk
                         and r["headline"] and r["headline"]["ate_rmse_m"] is not None)  # fmt: skip
            if pts:
                ax.plot(*zip(*pts, strict=True), marker="o", label=trk)
        ax.axhline(ATE_MAX_M * 1e3, color="grey", linestyle="--", linewidth=0.8)
        ax.set(title=target, xscale="log", yscale="log", xlabel="spin rate [deg/s]",
               ylabel="ATE [mm]")  # fmt: skip
    for ax in list(axes.flat)[len(targets) :]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle("ATE over the same 60 deg arc against spin rate (dashed: 10 mm)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    print(f"# plot: {path}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", help="comma-separated library targets (default: the sweep's)")
    ap.add_argument("--trackers", help="comma-separated tracker types (default: the sweep's)")
    ap.add_argument("--rates", help="comma-separated spin rates [deg/s] (default: the sweep's)")
    ap.add_argument("--out", type=Path, default=REPO / "runs" / "bench" / "spin_limits")
    ap.add_argument("--plot", type=Path, help="write the ATE plot here (PNG)")
    ap.add_argument("--timeout", type=float, default=900.0, help="per run [s]")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.KEY=VALUE",
                    help="override for every run, e.g. camera.duration_deg=120 (a longer arc, so "
                    "that the fastest spins give more than 5 frames)")  # fmt: skip
    ap.add_argument("--report-only", action="store_true", help="analyse the runs already there")
    args = ap.parse_args()
    grid = {axis: v for axis, v in (("camera.target", args.targets), ("tracker.type",
            args.trackers), ("camera.spin_rate_dps", args.rates)) if v}  # fmt: skip
    if not args.report_only:
        sweep(SWEEP, args.out, args.set, grid, args.timeout)
    rows = points(args.out)
    found = limits(rows)
    for (target, trk), (best, _) in found.items():
        figure(f"{target}.{trk}.spin_limit", best or 0.0, "deg/s")
    print(f"\nhighest spin rate that still tracks [deg/s], {len(rows)} runs:\n\n"
          f"{table(rows, found)}", flush=True)  # fmt: skip
    if args.plot:
        plot(rows, args.plot)


if __name__ == "__main__":
    main()
