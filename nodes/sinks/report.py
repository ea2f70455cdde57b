"""Report: `report.png` in the run folder at the end of the stream (see `nodes.lib.report`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from pydantic import Field, field_validator

from rvdslam.nodes.lib import evaluate, metrics, report
from rvdslam.nodes.lib.messages import Mesh, Pose
from rvdslam.nodes.sinks.evaluator import EvaluatorParams, locate_gt_mesh
from rvdslam.runtime.files import write_atomic
from rvdslam.runtime.messages import Status
from rvdslam.runtime.node import Emitted, Params, Sink

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
EVAL = EvaluatorParams.model_fields


class ReportParams(Params):
    path: str = Field("report.png", description="the picture, relative to the run folder")
    gt_mesh: str = Field("", description=EVAL["gt_mesh"].description)
    alignment: metrics.Alignment = Field(
        EVAL["alignment"].default, description=EVAL["alignment"].description
    )
    mesh_alignment: evaluate.MeshAlignment = Field(
        EVAL["mesh_alignment"].default, description=EVAL["mesh_alignment"].description
    )
    mesh_points: int = Field(
        20000, ge=100, le=500_000, description="surface points drawn for the mesh [points]"
    )

    @field_validator("path")
    @classmethod
    def _png(cls, path: str) -> str:
        if Path(path).suffix.lower() != ".png":
            raise ValueError(f"the report is a PNG: give a path ending in .png, not {path!r}")
        return path


class Report(Sink):
    """Draw report.png: trajectory vs ground truth (two views), errors, rates, mesh by error.

    Feed it the tracker's poses, the mapper's mesh and `status: "@telemetry"` for the rates;
    it draws once, at the end of the stream. Without ground truth it says so in the picture.
    """

    Params = ReportParams
    params: ReportParams
    inputs: ClassVar = {"poses": Pose, "mesh": Mesh, "status": Status}
    required_inputs = ("poses",)

    def setup(self) -> None:
        self.stamps: list[float] = []
        self.est: list[np.ndarray] = []
        self.gt: list[np.ndarray] = []
        self.mesh: Mesh | None = None
        self.rates: dict[str, tuple[list[float], list[float]]] = {}
        self.written: str | None = None

    def process(self, port: str, msg: Any) -> Emitted:
        if port == "poses" and msg.gt_pose is not None:
            self.stamps.append(float(msg.stamp))
            self.est.append(np.array(msg.T, dtype=float))
            self.gt.append(np.array(msg.gt_pose, dtype=float))
        elif port == "mesh":
            self.mesh = msg
        elif port == "status":
            rate = msg.values.get("rate_hz")
            if isinstance(rate, int | float) and not isinstance(rate, bool):
                t, hz = self.rates.setdefault(msg.node, ([], []))
                t.append(float(msg.stamp))
                hz.append(float(rate))
        return None

    def _data(self) -> report.ReportData:
        p = self.params
        gt = np.array(self.gt).reshape(-1, 4, 4)
        est = np.array(self.est).reshape(-1, 4, 4)
        data = report.ReportData(
            title=f"{self.ctx.graph}: {len(gt)} poses with ground truth",
            stamps=np.array(self.stamps),
            gt=gt,
            est=report.aligned(gt, est, p.alignment) if len(gt) else est,
            rates=self.rates,
        )
        al = None
        if len(gt):
            data.headline, al = evaluate.trajectory_report(
                data.stamps, gt, est, alignment=p.alignment if len(gt) >= 3 else "origin"
            )
            data.headline = data.headline["headline"]
        target = locate_gt_mesh(self.ctx, p.gt_mesh) if p.gt_mesh else None
        if self.mesh is not None and len(self.mesh.triangles) and target and target.exists():
            tv, tf = evaluate.read_mesh(target)
            al = evaluate.mesh_alignment(p.mesh_alignment, gt, est, al)
            pts = metrics.sample_surface(self.mesh.vertices, self.mesh.triangles, p.mesh_points)
            data.mesh_points = al.apply_points(pts) if al is not None else pts
            data.mesh_errors = metrics.surface_distances(data.mesh_points, tv, tf)
            data.headline["accuracy_median_m"] = float(np.median(data.mesh_errors))
        return data

    def finish(self) -> Emitted:
        path = self.ctx.path(self.params.path)

        def check(tmp: Path) -> str | None:
            with open(tmp, "rb") as f:
                return None if f.read(8) == PNG_MAGIC else "not a complete PNG"

        write_atomic(path, lambda tmp: report.draw(self._data(), tmp), check)
        self.written = str(path)
        return None

    def summary(self) -> dict[str, Any]:
        return {"path": self.written, "poses": len(self.est), "rate_series": len(self.rates)}
