"""Evaluator: trajectory and mesh metrics against ground truth, live and at the end of a run."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from rvdslam.nodes.lib import evaluate, metrics
from rvdslam.nodes.lib.messages import Mesh, Pose
from rvdslam.runtime.files import write_text_atomic
from rvdslam.runtime.node import Emitted, NodeContext, Params, Sink


class EvaluatorParams(Params):
    gt_mesh: str = Field(
        "",
        description="ground-truth mesh in the gt poses' frame: relative, the run folder (a "
        "source may write it), the graph's folder, then the shipped data; '' = none",
    )
    tolerance_m: float = Field(
        0.005, gt=0, le=1.0, description="distance for completeness and precision [m]"
    )
    rpe_delta_frames: int = Field(1, ge=1, description="RPE pair distance in frames [frames]")
    rpe_delta_s: float = Field(1.0, gt=0, description="RPE pair distance in time [s]")
    alignment: Literal["se3", "sim3", "origin", "none"] = Field(
        "se3", description="how the estimate is aligned to ground truth before ATE [-]"
    )
    mesh_alignment: evaluate.MeshAlignment = Field(
        "origin",
        description="how the mesh is brought into the gt frame: first pose onto first gt pose "
        "(both maps start at the first camera), the ATE alignment (ill-posed on short arcs), or as is",
    )
    samples: int = Field(
        20000, ge=100, le=2_000_000, description="surface points sampled per mesh [points]"
    )
    path: str = Field("metrics.json", description="file for the final metrics; '' = none")


def locate_gt_mesh(ctx: NodeContext, name: str) -> Path:
    """The run folder first (a source may write the mesh there), then beside the graph file,
    then the shipped data (`NodeContext.input_path`)."""
    return ctx.input_path(name)


def restarted(previous: np.ndarray, current: np.ndarray) -> bool:
    """Whether a pose is the origin again after one that was not: a tracker reset (a moving
    estimate is never exactly the identity, a re-initialised one always is)."""
    eye = np.eye(4)
    return np.array_equal(current, eye) and not np.array_equal(previous, eye)


class Evaluator(Sink):
    """ATE, RPE, end drift, tracking loss and mesh accuracy/completeness against ground truth.

    Ground truth comes with the poses (`Pose.gt_pose`, set when the source had it); the mesh
    input is optional and only the latest mesh counts. Running figures (tracking loss, RPE of
    the last step, error of the motion since the first pose) are updated on every pose; the
    full set is computed at the end of the stream, returned by `summary()` and written to
    `metrics.json`. Without ground truth the summary says so.
    """

    Params = EvaluatorParams
    inputs = {"poses": Pose, "mesh": Mesh}
    required_inputs = ("poses",)

    def setup(self) -> None:
        self.stamps: list[float] = []
        self.est: list[np.ndarray] = []
        self.gt: list[np.ndarray | None] = []
        self.ok: list[bool] = []
        self.mesh: Mesh | None = None
        self.meshes = 0
        self.report: dict[str, Any] | None = None
        self.gt_mesh: tuple[np.ndarray, np.ndarray] | None = None
        self.gt_mesh_missing: str | None = None
        self.restarts: list[float] = []  # stamps where the estimate began again at the origin

    def _load_gt_mesh(self) -> None:
        """Read the ground-truth mesh at the end: a source in the same run may write it."""
        if not self.params.gt_mesh or self.gt_mesh is not None:
            return
        path = locate_gt_mesh(self.ctx, self.params.gt_mesh)
        if path.exists():
            self.gt_mesh = evaluate.read_mesh(path)
        else:
            self.gt_mesh_missing = (
                f"gt_mesh {str(path)!r} does not exist: give an existing file, or let the "
                "source write it (scenario: target_path)"
            )

    def _check_gt_mesh(self) -> None:
        """At the first pose (a source writes its mesh before its first frame): say now, not
        only after the whole run, that the ground-truth mesh is nowhere to be found."""
        if self.params.gt_mesh and not locate_gt_mesh(self.ctx, self.params.gt_mesh).exists():
            self.ctx.log.warning(
                "%s: gt_mesh %r not found (run folder, beside the graph, shipped data): the mesh "
                "metrics will fail at the end unless a node of this run writes it",
                self.ctx.name,
                self.params.gt_mesh,
            )

    # --- input -------------------------------------------------------------------------------
    def process(self, port: str, msg: Pose | Mesh) -> Emitted:
        if port == "poses":
            assert isinstance(msg, Pose)
            if not self.est:
                self._check_gt_mesh()
            if self.est and restarted(self.est[-1], msg.T):
                self.restarts.append(float(msg.stamp))
            self.stamps.append(float(msg.stamp))
            self.est.append(np.array(msg.T, dtype=float))
            self.gt.append(None if msg.gt_pose is None else np.array(msg.gt_pose, dtype=float))
            self.ok.append(bool(msg.tracking_ok))
        elif port == "mesh":
            assert isinstance(msg, Mesh)
            self.mesh = msg
            self.meshes += 1
        return None

    def running(self) -> dict[str, Any]:
        """Cheap figures of what arrived so far (no alignment, no mesh distances)."""
        out: dict[str, Any] = {
            "poses": len(self.est),
            "poses_with_gt": sum(g is not None for g in self.gt),
            "meshes": self.meshes,
        }
        if self.ok:
            out["lost_fraction"] = metrics.tracking_loss(np.array(self.ok)).lost_fraction
        idx = [i for i, g in enumerate(self.gt) if g is not None]
        if len(idx) >= 2:
            gt = np.array([self.gt[i] for i in (idx[0], idx[-2], idx[-1])])
            est = np.array([self.est[i] for i in (idx[0], idx[-2], idx[-1])])
            t, r = metrics.relative_errors(gt, est, np.array([[1, 2], [0, 2]]))
            out["last_step_trans_m"], out["last_step_rot_deg"] = float(t[0]), float(r[0])
            out["since_first_trans_m"], out["since_first_rot_deg"] = float(t[1]), float(r[1])
        return out

    # --- end of stream -------------------------------------------------------------------------
    def finish(self) -> Emitted:
        self._load_gt_mesh()
        self.report = self.evaluate()
        if self.gt_mesh_missing:
            self.report["notes"].append(self.gt_mesh_missing)
        if self.params.path:  # atomic and size-checked: never half a metrics.json
            write_text_atomic(
                self.ctx.path(self.params.path), json.dumps(self.report, indent=2) + "\n"
            )
        if self.gt_mesh_missing:  # the trajectory metrics are written; still fail loudly
            raise FileNotFoundError(self.gt_mesh_missing)
        return None

    def evaluate(self) -> dict[str, Any]:
        """The full metrics of everything received."""
        report = evaluate.empty_report()
        idx = [i for i, g in enumerate(self.gt) if g is not None]
        report["ground_truth"] = bool(idx)
        report["poses"], report["poses_with_gt"], report["meshes"] = (
            len(self.est),
            len(idx),
            self.meshes,
        )
        if self.ok:
            report["headline"]["lost_fraction"] = metrics.tracking_loss(
                np.array(self.ok)
            ).lost_fraction
        report, alignment = self._trajectory_part(report, idx)
        self._mesh_part(report, idx, alignment)
        return report

    def _trajectory_part(
        self, report: dict[str, Any], idx: list[int]
    ) -> tuple[dict[str, Any], np.ndarray | None]:
        """Trajectory metrics of the poses with ground truth, and the alignment they used."""
        p = self.params
        alignment = None
        if idx:
            report, alignment = evaluate.trajectory_report(
                np.array([self.stamps[i] for i in idx]),
                np.array([self.gt[i] for i in idx]),
                np.array([self.est[i] for i in idx]),
                tracking_ok=np.array(self.ok),
                alignment=p.alignment,
                rpe_delta_frames=p.rpe_delta_frames,
                rpe_delta_s=p.rpe_delta_s,
                report=report,
            )
        elif self.est:
            report["notes"].append("no ground truth in the poses: trajectory metrics skipped")
        else:
            report["notes"].append("no pose received")
        if self.restarts:
            report["restarts"] = self.restarts
            report["notes"].append(
                f"the estimate restarted at the origin {len(self.restarts)} time(s) (a reset, "
                f"at t = {', '.join(f'{t:.3f}' for t in self.restarts)} s): poses after a "
                "restart are in a new map frame, so ATE, drift and the mesh alignment mix "
                "frames; evaluate the segments separately"
            )
        return report, alignment

    def _mesh_part(
        self, report: dict[str, Any], idx: list[int], alignment: np.ndarray | None
    ) -> None:
        """Reconstruction metrics of the last mesh against the target mesh, into `report`."""
        p = self.params
        if self.gt_mesh is None:
            if self.mesh is not None:
                report["notes"].append("no gt_mesh given: reconstruction metrics skipped")
            return
        if self.mesh is None:
            report["notes"].append("no mesh received: reconstruction metrics skipped")
            return
        first = idx[:1]
        alignment = evaluate.mesh_alignment(
            p.mesh_alignment,
            np.array([self.gt[i] for i in first]).reshape(-1, 4, 4),
            np.array([self.est[i] for i in first]).reshape(-1, 4, 4),
            alignment,
        )
        evaluate.mesh_report(
            self.mesh.vertices,
            self.mesh.triangles,
            *self.gt_mesh,
            alignment=alignment,
            tolerance_m=p.tolerance_m,
            samples=p.samples,
            report=report,
        )

    def summary(self) -> dict[str, Any]:
        if self.report is None:
            return {"final": False, **self.running()}
        # `metrics` is what the runtime lifts to the top of summary.json (and sweeps tabulate)
        return {"final": True, **self.report, "metrics": self.report["headline"]}
