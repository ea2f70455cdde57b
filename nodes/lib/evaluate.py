"""Evaluation of a run against ground truth, as a JSON-able dict and a plain-text report.

`evaluate_files` is what `rvdslam eval --gt --est --mesh --gt-mesh` runs; the `evaluator` sink
calls the same `trajectory_report` / `mesh_report` on what it received, so a live run and an
offline evaluation of its files give the same figures. Every report has:

- `headline`: flat figures for sweeps and tables (`ate_rmse_m`, `rpe_frame_trans_rmse_m`,
  `drift_rot_deg`, `accuracy_median_m`, `completeness`, ...), None when not computable;
- `trajectory` / `reconstruction`: the full results (see `rvdslam.nodes.lib.metrics`);
- `notes`: why something is missing (no ground truth, no mesh, too few poses).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np

from rvdslam.nodes.lib import metrics, tum

HEADLINE_KEYS = (
    "ate_rmse_m",
    "ate_max_m",
    "rpe_frame_trans_rmse_m",
    "rpe_frame_rot_rmse_deg",
    "rpe_second_trans_rmse_m",
    "rpe_second_rot_rmse_deg",
    "drift_trans_m",
    "drift_rot_deg",
    "lost_fraction",
    "accuracy_median_m",
    "accuracy_p95_m",
    "completeness",
)


def empty_report() -> dict[str, Any]:
    """A report with every headline figure None."""
    return {"headline": dict.fromkeys(HEADLINE_KEYS), "notes": []}


def trajectory_report(
    stamps: np.ndarray,
    gt: np.ndarray,
    est: np.ndarray,
    tracking_ok: np.ndarray | None = None,
    alignment: metrics.Alignment = "se3",
    rpe_delta_frames: int = 1,
    rpe_delta_s: float = 1.0,
    report: dict[str, Any] | None = None,
) -> tuple[dict[str, Any], metrics.AlignmentResult | None]:
    """Fill `report` with the metrics of associated (N,4,4) poses; returns it and the alignment.

    `stamps` are the associated stamps; `tracking_ok` the tracker's flags for these poses.
    """
    report = report if report is not None else empty_report()
    h = report["headline"]
    traj: dict[str, Any] = {"poses": len(est)}
    if tracking_ok is not None:
        tr = metrics.tracking_loss(tracking_ok)
        traj["tracking"] = tr.to_dict()
        h["lost_fraction"] = tr.lost_fraction
    report["trajectory"] = traj
    if len(est) == 0:
        report["notes"].append("no pose with ground truth: trajectory metrics skipped")
        return report, None
    res = metrics.ate(gt, est, alignment)
    traj["ate"] = res.to_dict()
    h["ate_rmse_m"], h["ate_max_m"] = res.trans_m.rmse, res.trans_m.max
    if len(est) < 2:
        report["notes"].append("a single pose: RPE and drift need two")
        return report, res.alignment
    for name, r in (
        ("rpe_frame", metrics.rpe(gt, est, rpe_delta_frames, "frames")),
        ("rpe_second", metrics.rpe(gt, est, rpe_delta_s, "seconds", stamps=stamps)),
    ):
        traj[name] = r.to_dict()
        h[f"{name}_trans_rmse_m"] = r.trans_m.rmse if r.pairs else None
        h[f"{name}_rot_rmse_deg"] = r.rot_deg.rmse if r.pairs else None
        if not r.pairs:
            report["notes"].append(f"{name}: the run is shorter than the delta")
    d = metrics.end_drift(gt, est, stamps)
    traj["drift"] = d.to_dict()
    h["drift_trans_m"], h["drift_rot_deg"] = d.trans_m, d.rot_deg
    return report, res.alignment


def mesh_report(
    vertices: np.ndarray,
    triangles: np.ndarray,
    gt_vertices: np.ndarray,
    gt_triangles: np.ndarray,
    alignment: metrics.AlignmentResult | None = None,
    tolerance_m: float = 0.005,
    samples: int = 20000,
    report: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Fill `report` with accuracy and completeness of a mesh against the ground-truth mesh.

    `alignment` (from the trajectory) brings the mesh from the map frame into the ground
    truth's frame; None: the mesh is taken to be in that frame already.
    """
    report = report if report is not None else empty_report()
    v = np.asarray(vertices, dtype=float)
    if alignment is not None:
        v = alignment.apply_points(v)
    res = metrics.reconstruction(
        v, triangles, gt_vertices, gt_triangles, tolerance_m=tolerance_m, samples=samples
    )
    rec = res.to_dict()
    rec["mesh_alignment"] = alignment.method if alignment is not None else "none"
    rec["vertices"] = len(v)
    rec["triangles"] = int(np.asarray(triangles).reshape(-1, 3).shape[0])
    report["reconstruction"] = rec
    h = report["headline"]
    for key in ("accuracy_median_m", "accuracy_p95_m", "completeness"):
        h[key] = rec[key]  # None (not NaN) for an empty mesh
    return report


MeshAlignment = Literal["origin", "trajectory", "none"]


def mesh_alignment(
    how: MeshAlignment,
    gt: np.ndarray,
    est: np.ndarray,
    trajectory: metrics.AlignmentResult | None,
) -> metrics.AlignmentResult | None:
    """How a mesh in the estimate's map frame is brought into the ground truth's frame.

    `origin`: the first estimated pose onto the first ground-truth pose (both maps start at
    the first camera); `trajectory`: the ATE alignment (ill-posed on short arcs); `none`: as is.
    The evaluator node and `rvdslam eval` both use this, so their mesh figures agree.
    """
    if how == "none":
        return None
    if how == "origin" and len(gt):
        return metrics.align(gt[:1], est[:1], "origin")
    return trajectory


def read_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N,3) and triangles (M,3) of a mesh file Open3D reads (ply, obj, stl, off, ...)."""
    import open3d as o3d

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    m = o3d.io.read_triangle_mesh(str(path))
    if len(m.vertices) == 0:
        raise ValueError(f"{path}: no vertices read (unsupported or empty mesh file)")
    return np.asarray(m.vertices).copy(), np.asarray(m.triangles).copy()


def evaluate_files(
    gt: Path | None,
    est: Path | None,
    mesh: Path | None = None,
    gt_mesh: Path | None = None,
    max_gap_s: float = 0.02,
    *,
    alignment: metrics.Alignment = "se3",
    rpe_delta_frames: int = 1,
    rpe_delta_s: float = 1.0,
    tolerance_m: float = 0.005,
    samples: int = 20000,
    mesh_alignment_how: MeshAlignment = "origin",
) -> dict[str, Any]:
    """Evaluate TUM trajectory files (associated by timestamp) and optionally a mesh.

    With both trajectories, the mesh is moved into the ground truth's frame as
    `mesh_alignment_how` says (see `mesh_alignment`); without, it is compared as it is.
    """
    report = empty_report()
    report["inputs"] = {
        "gt": str(gt) if gt else None,
        "est": str(est) if est else None,
        "mesh": str(mesh) if mesh else None,
        "gt_mesh": str(gt_mesh) if gt_mesh else None,
        "max_gap_s": max_gap_s,
    }
    al = None
    gt_assoc = est_assoc = np.zeros((0, 4, 4))
    if gt is not None and est is not None:
        t_gt, P_gt = tum.read_trajectory(gt)
        t_est, P_est = tum.read_trajectory(est)
        i_gt, i_est = metrics.match_stamps(t_gt, t_est, max_gap_s)
        if i_gt.size == 0:
            raise ValueError(f"{est}: no timestamp within {max_gap_s} s of one in {gt}")
        gt_assoc, est_assoc = P_gt[i_gt], P_est[i_est]
        report, al = trajectory_report(
            t_est[i_est],
            gt_assoc,
            est_assoc,
            alignment=alignment,
            rpe_delta_frames=rpe_delta_frames,
            rpe_delta_s=rpe_delta_s,
            report=report,
        )
        report["trajectory"].update(
            matched=int(i_gt.size), gt_poses=len(t_gt), est_poses=len(t_est)
        )
    elif gt is not None or est is not None:
        report["notes"].append("trajectory metrics need both --gt and --est")
    if mesh is not None and gt_mesh is not None:
        v, f = read_mesh(mesh)
        gv, gf = read_mesh(gt_mesh)
        if gt is not None and est is not None:
            al = mesh_alignment(mesh_alignment_how, gt_assoc, est_assoc, al)
        mesh_report(v, f, gv, gf, al, tolerance_m, samples, report=report)
    elif mesh is not None or gt_mesh is not None:
        report["notes"].append("reconstruction metrics need both --mesh and --gt-mesh")
    return report


# --- plain-text report -------------------------------------------------------------------------
def _mm(x: float | None) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{1000 * x:.2f}"


def _deg(x: float | None) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.3f}"


def format_report(report: dict[str, Any]) -> str:
    """A readable table of a report for the terminal (translations in mm, angles in deg)."""
    lines: list[str] = []
    row = "{:<28} {:>10} {:>10} {:>10} {:>10}  {}"
    traj = report.get("trajectory", {})
    if "ate" in traj:
        head = f"trajectory: {traj.get('poses', 0)} poses evaluated"
        if "matched" in traj:
            head += f" ({traj['matched']} of {traj['gt_poses']} ground-truth stamps matched)"
        al = traj["ate"]["alignment"]
        head += f", alignment {al['method']}"
        if al["method"] == "sim3":
            head += f" (scale {al['scale']:.4f})"
        lines += [head, row.format("metric", "rmse", "mean", "median", "max", "unit")]
        a = traj["ate"]["trans_m"]
        lines.append(
            row.format("ATE", *(_mm(a[k]) for k in ("rmse", "mean", "median", "max")), "mm")
        )
        for name, label in (("rpe_frame", "frame"), ("rpe_second", "s")):
            r = traj.get(name)
            if not r or not r["pairs"]:
                continue
            d = r["delta"]
            what = f"{int(d)} {label}" if label == "frame" else f"{d:g} {label}"
            t, q = r["trans_m"], r["rot_deg"]
            keys = ("rmse", "mean", "median", "max")
            lines.append(row.format(f"RPE per {what} (trans)", *(_mm(t[k]) for k in keys), "mm"))
            lines.append(row.format(f"RPE per {what} (rot)", *(_deg(q[k]) for k in keys), "deg"))
        if "drift" in traj:
            d = traj["drift"]
            lines.append(
                f"end drift first->last: {_mm(d['trans_m'])} mm, {_deg(d['rot_deg'])} deg"
                f" (true motion {_mm(d['gt_path_m'])} mm path, {_deg(d['gt_rot_deg'])} deg,"
                f" {d['duration_s']:.2f} s)"
            )
    if "tracking" in traj:
        t = traj["tracking"]
        lines.append(
            f"tracking lost: {t['lost']} of {t['frames']} frames ({t['lost_fraction']:.1%})"
        )
    rec = report.get("reconstruction")
    if rec:
        tol = _mm(rec["tolerance_m"])
        lines += [
            f"reconstruction: {rec['vertices']} vertices, mesh alignment {rec['mesh_alignment']}",
            f"  accuracy  median {_mm(rec['accuracy_median_m'])} mm, "
            f"p95 {_mm(rec['accuracy_p95_m'])} mm, mean {_mm(rec['accuracy_mean_m'])} mm",
            f"  completeness {rec['completeness']:.1%}, precision {rec['precision']:.1%}, "
            f"F-score {rec['fscore']:.1%} (within {tol} mm)",
        ]
    for note in report.get("notes", []):
        lines.append(f"note: {note}")
    return "\n".join(lines) + "\n"
