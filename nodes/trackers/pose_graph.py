"""Pose graph after any tracker: key frames, loop closure and global optimisation (dvo_slam's idea).

A tumbling target shows the same sides again every revolution, so the drift of frame-to-frame
odometry can be taken out by closing loops. Per tracked frame:

1. **Key frames** are chosen by motion (rotation / translation since the last key frame) and
   by overlap (share of the frame's pixels that reproject onto the last key frame's depth).
2. **Odometry edges** join consecutive key frames: the tracker's relative pose, optionally
   refined by point-to-plane ICP between the two key frames' clouds (dense key frame to key
   frame alignment drifts far less than chaining hundreds of frame-to-frame steps), with the
   information matrix from the aligned clouds. A few more **local edges** join a new key frame
   to the ones before the previous. An ICP edge keeps its answer and its information only in
   the directions its data constrains (`edge_degenerate_ratio`); the tracker's steps decide
   the others. Frames between key frames keep the tracker's pose relative to their key frame
   (`refine_frames` aligns them by ICP instead: it made no case of the model tracker or
   RGB-D odometry better, but helps KISS-ICP, whose shipped graph turns it on).
3. **Loop candidates**: key frames whose viewing direction in the map frame is within
   `loop_angle_deg` of the new key frame's (the target shows that side again) and which are
   at least `loop_min_travel_deg` of accumulated rotation back (not recent). Each is
   confirmed by multi-scale point-to-plane ICP against that key frame's cloud and accepted
   only with enough fitness, a small RMSE and a correction of the predicted pose within
   bounds; a rotated copy of another side does not pass.
4. After a new loop edge the graph is optimised with Open3D's `global_optimization`
   (Levenberg-Marquardt, line process pruning of bad loops), and the corrected key-frame
   poses are published on `keyframe_poses`.

5. At the end of the stream, once a loop is closed, the global refinement
   (`nodes/lib/graph_refinement.py`), then the motion prior (`nodes/lib/motion_prior.py`):
   one constant twist fitted to the key frames whose clouds constrain every direction,
   carried by edges where the clouds are weak, weighted by how well it fits the run. Each is
   taken back if the optimised graph then bends a checked edge (`_checked`).

Outputs: `poses` / `frames` for each frame, corrected with the latest graph (the frame's
odometry relative to its key frame, applied to the key frame's corrected pose); `keyframes`
(each new key frame with its images, for the `keyframe_tsdf` mapper); `keyframe_poses` (the
corrected pose of every key frame, `seq` = the key frame's seq, after each optimisation and
after the end-of-stream refinement and prior);
`trajectory` (at the end of the stream: every frame's pose under the final graph, for
trajectory writers and the evaluator; the last frame is made a key frame first, so the end of
the run is aligned and loop-checked too).

Cost: per frame the overlap test (and with `refine_frames` one small ICP); per key frame the clouds, up to 1 + `local_edges` edge ICPs
and `loop_candidates` multi-scale loop ICPs; an optimisation only after a new loop edge.
Memory: one down-sampled cloud per key frame (the images go to the mapper).

Never worse than the odometry: ICP replaces the tracker's step only where it disagrees beyond
the noise (`edge_agree_*`), an edge ICP could not check claims almost no information,
corrections are measured at the view (`nodes/lib/alignment.py`), and with no loop kept the
steps give a tracker whose errors cancel its motion back where the clouds are weak
(`nodes/lib/step_errors.py`). The parts live in
`nodes/lib/keyframe_cloud.py` (clouds, overlap), `nodes/lib/edge_information.py`,
`nodes/lib/alignment.py` (checked ICP, rivals), `nodes/lib/graph_refinement.py`,
`nodes/lib/motion_prior.py` and `pose_graph_params.py`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from rvdslam.nodes.lib import alignment, graph_refinement, motion_prior, se3
from rvdslam.nodes.lib import keyframe_cloud as clouds
from rvdslam.nodes.lib import step_errors as steps
from rvdslam.nodes.lib.alignment import Alignment, Gate, registration
from rvdslam.nodes.lib.edge_information import (
    constrained_only,
    constraint,
    edge_information,
    keep_guess,
    unconstrained_only,
)
from rvdslam.nodes.lib.messages import Pose, PosedFrame, RGBDFrame
from rvdslam.nodes.trackers.pose_graph_params import PoseGraphParams
from rvdslam.runtime.node import Emitted, Processor

if TYPE_CHECKING:
    import open3d as o3d


@dataclass
class KeyFrame:
    """What the graph keeps of a key frame: its cloud for loop checks, and its poses.

    The images go to the mapper on `keyframes`; only the newest key frame's are kept here
    (for the overlap test), so memory per key frame is its down-sampled cloud.
    """

    index: int  # node id in the graph
    seq: int
    stamp: float
    gt_pose: np.ndarray | None
    T_odom: np.ndarray  # the tracker's pose of it
    cloud: o3d.geometry.PointCloud  # camera frame, with normals, down-sampled
    travel_deg: float  # rotation from the first key frame, summed over key-frame steps [deg]
    segment: int = 0  # tracked stretch it lies in: a lost frame starts the next


@dataclass
class FrameRecord:
    """What the graph remembers of every frame, to re-express it under a corrected graph."""

    seq: int
    stamp: float
    gt_pose: np.ndarray | None
    tracking_ok: bool
    key: int  # index of the key frame it is relative to (-1: none yet)
    T_key_frame: np.ndarray  # its pose relative to that key frame (T_map_frame if key < 0)
    refined: bool = False  # T_key_frame from frame to key frame ICP, not from the tracker


# Copies of the key frames' poses, the edges, the loops and the pruned-loop count
Snapshot = tuple[list[np.ndarray], list[Any], list[tuple[int, int]], int]

# An unchecked edge at 1e-2 of the information of a checked one: on the debris target after
# KISS-ICP the two edges ICP refused (rotation corrections of 10-11 deg, beyond the bound)
# carried 20 deg of the odometry's error, and at full weight the optimiser bent the checked
# edges instead, so the consistency test took the true loops back.
UNCHECKED_WEIGHT = 1e-2


class PoseGraph(Processor):
    """Key frames, loop closure and Open3D pose-graph optimisation after any tracker."""

    Params = PoseGraphParams
    inputs = {"frames": PosedFrame}
    outputs = {
        "poses": Pose,
        "frames": PosedFrame,
        "keyframes": PosedFrame,
        "keyframe_poses": Pose,
        "trajectory": Pose,
    }
    params: PoseGraphParams

    def setup(self) -> None:
        self.graph = registration().PoseGraph()
        self.keyframes: list[KeyFrame] = []
        self.history: list[FrameRecord] = []
        self.frames_refined = 0
        self.loops: list[tuple[int, int]] = []  # accepted (source, target) key-frame pairs
        self.loop_checks = 0
        self.loops_rejected = 0
        self.loops_pruned = 0
        self.loops_reverted = 0
        self.loop_log: list[dict[str, Any]] = []  # every loop check with its evidence
        self.optimisations = 0
        self.unchecked: set[tuple[int, int]] = set()  # odometry edges ICP could not check
        self.anchored: set[tuple[int, int]] = set()  # edges of an anchored tracker's poses
        self.refined: set[tuple[int, int]] = set()  # odometry edges that took ICP's answer
        self.step_corrections = steps.StepCorrections()  # ICP's of the tracker's steps
        # refined steps with the tracker's motion where the clouds are weak (`_tracker_where_weak`)
        self.weak_steps: dict[tuple[int, int], np.ndarray] = {}
        self.tracker_steps: dict[str, Any] | None = None  # what `_tracker_where_weak` did
        self._segment = 0  # `KeyFrame.segment` of the next key frame
        self.process_s = 0.0
        # CPU of the calling thread: the wall rate under a loaded machine says little (ICP
        # runs on this thread, `open3d_serial`)
        self.process_cpu_s = 0.0
        self.optimise_s = 0.0
        self.frames_in = 0
        self._key_image: RGBDFrame | None = None  # the newest key frame's images
        self._tail: PosedFrame | None = None  # the last tracked frame if not a key frame
        self.refinement: graph_refinement.Refinement | None = None  # at the end of the stream
        self.prior: dict[str, Any] | None = None  # what the motion prior did (`_motion_prior`)

    # --- per frame ------------------------------------------------------------------------
    def process(self, port: str, msg: PosedFrame) -> Emitted:
        t0, c0 = time.perf_counter(), time.thread_time()
        self.frames_in += 1
        T_odom = np.array(msg.pose, dtype=float)
        out: list[tuple[str, Any]] = []
        self._segment += not msg.tracking_ok
        if msg.tracking_ok and self._is_keyframe(msg, T_odom):
            out += self._add_keyframe(msg, T_odom)
            self._tail = None
        elif msg.tracking_ok:
            self._tail = msg
        if self.keyframes:
            kf = self.keyframes[-1]
            T_kf_frame = se3.inv(kf.T_odom) @ T_odom
            refined = False
            if self.params.refine_frames and msg.tracking_ok and kf.seq != msg.seq:
                check = self.align_frame(msg, kf, T_kf_frame)
                if check.accepted and not self._agrees(check):
                    T_kf_frame, refined = check.T_target_source, True
                    self.frames_refined += 1
            rec = FrameRecord(
                msg.seq, msg.stamp, msg.gt_pose, msg.tracking_ok, kf.index, T_kf_frame, refined
            )
            T = self.node_pose(kf.index) @ T_kf_frame
        else:  # lost before the first key frame: pass the tracker's pose through
            rec = FrameRecord(msg.seq, msg.stamp, msg.gt_pose, msg.tracking_ok, -1, T_odom)
            T = T_odom
        self.history.append(rec)
        out.append(
            ("poses", self._pose(msg.seq, msg.stamp, T, msg.gt_pose, msg.tracking_ok, msg.quality))
        )
        out.append(("frames", msg.replace(pose=T)))
        self.process_s += time.perf_counter() - t0
        self.process_cpu_s += time.thread_time() - c0
        return out

    def _is_keyframe(self, msg: PosedFrame, T_odom: np.ndarray) -> bool:
        if not self.keyframes:
            return True
        p = self.params
        kf = self.keyframes[-1]
        T_kf_frame = se3.inv(kf.T_odom) @ T_odom
        if np.degrees(se3.rotation_angle(T_kf_frame)) >= p.keyframe_deg:
            return True
        if np.linalg.norm(T_kf_frame[:3, 3]) >= p.keyframe_m:
            return True
        return (
            p.keyframe_overlap > 0
            and clouds.overlap(msg, self._key_image, T_kf_frame) < p.keyframe_overlap
        )

    def _add_keyframe(self, msg: PosedFrame, T_odom: np.ndarray) -> list[tuple[str, Any]]:
        p = self.params
        index = len(self.keyframes)
        frame = RGBDFrame(**{f.name: getattr(msg, f.name) for f in dataclasses.fields(RGBDFrame)})
        # own copies: a view would pin the whole received buffer (or a caller's big array)
        frame = frame.replace(
            depth=np.array(msg.depth),
            color=None if msg.color is None else np.array(msg.color),
            raw_depth=None,
            raw_color=None,
            ir=None,
        )
        cloud = self.cloud_of(frame)
        travel = 0.0  # summed key frame to key frame, so per-frame jitter does not add up
        if self.keyframes:
            prev = self.keyframes[-1]
            step = np.degrees(se3.rotation_angle(se3.inv(prev.T_odom) @ T_odom))
            travel = prev.travel_deg + step
        kf = KeyFrame(index, msg.seq, msg.stamp, msg.gt_pose, T_odom, cloud, travel, self._segment)
        self._key_image = frame
        if index == 0:
            self.graph.nodes.append(registration().PoseGraphNode(T_odom.copy()))
        else:
            prev = self.keyframes[-1]
            T_prev_kf, step_info = self._edge(kf, prev)
            self.graph.nodes.append(
                registration().PoseGraphNode(self.node_pose(prev.index) @ T_prev_kf)
            )
            for older in self.keyframes[-1 - p.local_edges : -1]:
                self._local_edge(kf, older)
            if p.tracker_poses == "anchored":
                for older in self.keyframes[max(0, index - p.anchored_edges) : -1]:
                    self._anchored_edge(kf, older, step_info)
        self.keyframes.append(kf)
        out: list[tuple[str, Any]] = []
        if index > 0 and self._close_loops(kf):
            out += self._keyframe_poses()
        fields = {f.name: getattr(frame, f.name) for f in dataclasses.fields(RGBDFrame)}
        out.append(("keyframes", PosedFrame(**fields, pose=self.node_pose(index))))
        return out

    def cloud_of(self, frame: RGBDFrame) -> o3d.geometry.PointCloud:
        """A key-frame cloud of `frame` (about `cloud_pixels` points before the voxel grid)."""
        p = self.params
        stride = clouds.stride_for(frame, p.cloud_pixels)
        return clouds.keyframe_cloud(frame, stride, p.voxel_size, p.depth_max, p.cloud_max_points)

    # --- edges ----------------------------------------------------------------------------
    def _edge(self, kf: KeyFrame, prev: KeyFrame) -> tuple[np.ndarray, np.ndarray]:
        """Add the odometry edge prev <- kf; returns T_prev_kf and its information at full
        weight.

        ICP's answer replaces the tracker's step only when it passes its gate and differs by
        more than `edge_agree_*`; an edge ICP could not check keeps the tracker's step with
        `UNCHECKED_WEIGHT` of its information (it claims no constraint it has not shown) and
        is left out of the consistency test, so a loop bends it first."""
        p = self.params
        guess = se3.inv(prev.T_odom) @ kf.T_odom
        T, weight = guess, 1.0
        info = None  # the information at T, once computed (1.9 ms for a key-frame cloud)
        if p.refine_edges:
            check = self.align(kf, prev, guess, p.edge_max_dist)
            if check.accepted:
                icp = check.T_target_source
                at_icp = edge_information(kf.cloud, prev.cloud, p.edge_max_dist[-1], icp)
                weak = constraint(at_icp, prev.cloud, p.anchored_ratio)
                self.step_corrections.add(weak, se3.log(icp @ se3.inv(guess)))
                if not self._agrees(check):
                    T, _ = self._constrained(icp, guess, kf, prev, at_icp)
                    info = at_icp if T is icp else None  # ICP's answer whole: already known
                    self.refined.add((kf.index, prev.index))
                    self.weak_steps[(kf.index, prev.index)] = keep_guess(icp, guess, weak)
            else:
                weight = UNCHECKED_WEIGHT
                self.unchecked.add((kf.index, prev.index))
        if info is None:
            info = edge_information(kf.cloud, prev.cloud, p.edge_max_dist[-1], T)
        self.graph.edges.append(
            registration().PoseGraphEdge(kf.index, prev.index, T, weight * info, uncertain=False)
        )
        return T, info

    def _anchored_edge(self, kf: KeyFrame, older: KeyFrame, step_info: np.ndarray) -> None:
        """An edge older <- kf carrying an anchored tracker's relative pose (`tracker_poses`)
        in the directions where the two clouds' alignment is weak (below `anchored_ratio`
        of the strongest: the upper stage's roll), with `anchored_weight` of the step edge's
        information there whatever the span, since the tracker's error does not grow with
        it; nothing where ICP is strong, nor across lost tracking. ICP's steps and the loops
        decide the rest (at full rank these edges held the model tracker's own error in:
        debris 8.8 -> 59.2 mm, geo 3.5 -> 11.6)."""
        if older.segment != kf.segment:
            return
        p = self.params
        T = se3.inv(older.T_odom) @ kf.T_odom
        info = edge_information(kf.cloud, older.cloud, p.edge_max_dist[-1], T)
        weak = constraint(info, older.cloud, p.anchored_ratio)
        if not weak.degenerate:
            return
        scale = np.linalg.eigvalsh(step_info)[-1] / np.linalg.eigvalsh(info)[-1]
        claim = p.anchored_weight * scale * unconstrained_only(info, weak)
        self.graph.edges.append(
            registration().PoseGraphEdge(kf.index, older.index, T, claim, uncertain=False)
        )
        self.anchored.add((kf.index, older.index))

    def _constrained(
        self,
        T: np.ndarray,
        guess: np.ndarray,
        kf: KeyFrame,
        prev: KeyFrame,
        info: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """ICP's answer in the directions its data constrains (`edge_degenerate_ratio`), the
        `guess` in the others (a sphere's rotation, the stage's roll), as a left correction
        of the guess in `prev`'s frame, where the information's points are; and the
        information of the answer (`info`, if already computed at `T`) without the
        unconstrained directions."""
        p = self.params
        if info is None:
            info = edge_information(kf.cloud, prev.cloud, p.edge_max_dist[-1], T)
        weak = constraint(info, prev.cloud, p.edge_degenerate_ratio)
        if not weak.degenerate:
            return T, info
        return keep_guess(T, guess, weak), constrained_only(info, weak)

    def _tracker_where_weak(self) -> list[tuple[str, Any]]:
        """With no loop kept the graph is the chain of its steps, and has no evidence
        against the tracker beyond them. If ICP's corrections of the steps say the tracker's
        errors cancel (`step_errors`: variance ratio over `cancel_horizon` steps below
        `cancel_ratio`), the refined steps take the tracker's motion back in the directions
        their clouds constrain weakly (below `anchored_ratio`) and the key frames are
        chained again; their poses out on `keyframe_poses` if so.

        The model tracker on the nutating upper stage at 10 deg/s (no loop candidate all run):
        ICP's steps were more accurate than the tracker's (0.34 against 0.69 deg on average),
        but chained they made 67.9 mm ATE, end 120.8 mm / 3.80 deg, of the tracker's 28.0 mm,
        49.9 mm / 1.06 deg, their roll errors adding up where the tracker's cancel (variance
        ratio 0.69); with the tracker's motion below 0.02: 25.8 mm, 38.1 mm / 0.81 deg (the
        tracker's poses outright: 28.0 mm)."""
        p = self.params
        ratio = self.step_corrections.variance_ratio(p.cancel_horizon)
        cancel = ratio is not None and ratio < p.cancel_ratio
        apply = cancel and not self.loops and not self.loops_pruned  # the poses are the chain
        self.tracker_steps = {
            "variance_ratio": None if ratio is None else round(ratio, 4),
            "applied": apply,
        }
        if not apply:
            return []
        for e in self.graph.edges:
            T = self.weak_steps.get((e.source_node_id, e.target_node_id))
            if T is not None:
                e.transformation = T
        chain = {(e.source_node_id, e.target_node_id): e for e in self.graph.edges}
        for k in self.keyframes[1:]:
            step = np.array(chain[(k.index, k.index - 1)].transformation)
            self.graph.nodes[k.index].pose = self.node_pose(k.index - 1) @ step
        return self._keyframe_poses()

    def _agrees(self, check: Alignment) -> bool:
        """ICP's correction is within `edge_agree_*`: the tracker's step is kept."""
        p = self.params
        return check.correction_m < p.edge_agree_m and check.correction_deg < p.edge_agree_deg

    def _local_edge(self, kf: KeyFrame, older: KeyFrame) -> None:
        """A checked extra edge to a recent key frame (uncertain: the optimiser may prune it).
        Its guess is the chain of checked edges, so a correction beyond `edge_verify_deg`
        is refused (on the upper stage at 60 deg/s such local edges, 4-10 deg, were wrong)."""
        guess = se3.inv(self.node_pose(older.index)) @ self.node_pose(kf.index)
        check = self.align(kf, older, guess, self.params.edge_max_dist)
        if check.accepted and check.correction_deg <= self.params.edge_verify_deg:
            T, info = self._constrained(check.T_target_source, guess, kf, older)
            self.graph.edges.append(
                registration().PoseGraphEdge(kf.index, older.index, T, info, uncertain=True)
            )

    def _gate(self, cloud: o3d.geometry.PointCloud, sigmas: float, fitness: float,
              max_m: float, max_deg: float) -> Gate:  # fmt: skip
        """An acceptance test onto `cloud`: RMSE within `sigmas` of the noise at its depth."""
        depth = clouds.median_depth(cloud)
        return Gate(fitness, alignment.rmse_limit(sigmas, depth, self.params.voxel_size),
                    max_m, max_deg)  # fmt: skip

    def _edge_gate(self, cloud: o3d.geometry.PointCloud, sigmas: float) -> Gate:
        p = self.params
        return self._gate(cloud, sigmas, p.edge_min_fitness, p.edge_max_correction_m,
                          p.edge_max_correction_deg)  # fmt: skip

    def align(
        self,
        source: KeyFrame,
        target: KeyFrame,
        guess: np.ndarray,
        distances: list[float],
        bounds: tuple[float, float] | None = None,
    ) -> Alignment:
        """Multi-scale ICP of `source`'s cloud onto `target`'s from `guess`: with `bounds`
        [m, deg] gated as a loop, without as an edge."""
        p = self.params
        if bounds is None:
            gate = self._edge_gate(target.cloud, p.edge_rmse_sigmas)
        else:
            gate = self._gate(target.cloud, p.loop_rmse_sigmas, p.loop_min_fitness, *bounds)
        return alignment.checked(source.cloud, target.cloud, guess, distances, gate)

    def align_frame(self, frame: RGBDFrame, kf: KeyFrame, guess: np.ndarray) -> Alignment:
        """One-scale ICP of about `frame_pixels` of the frame's points onto its key frame."""
        import open3d as o3d

        p = self.params
        pts = clouds.points(frame, clouds.stride_for(frame, p.frame_pixels), p.depth_max)
        source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        gate = self._edge_gate(kf.cloud, p.frame_rmse_sigmas)
        return alignment.checked(source, kf.cloud, guess, p.edge_max_dist[-1:], gate, 15)

    # --- loops ----------------------------------------------------------------------------
    def loop_candidates(self, kf: KeyFrame) -> list[KeyFrame]:
        """Earlier key frames showing the same side: viewing directions close, not recent."""
        p = self.params
        z = self.node_pose(kf.index)[:3, 2]
        found = []
        for other in self.keyframes:
            if other.index >= kf.index or kf.travel_deg - other.travel_deg < p.loop_min_travel_deg:
                continue
            if (kf.index, other.index) in self.loops:
                continue
            cos = float(np.dot(z, self.node_pose(other.index)[:3, 2]))
            angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
            if angle <= p.loop_angle_deg:
                found.append((angle, other))
        found.sort(key=lambda a: a[0])
        return [o for _, o in found[: p.loop_candidates]]

    def _close_loops(self, kf: KeyFrame) -> bool:
        """Verify each candidate (`verify_loop`), add the accepted as uncertain edges, and
        optimise; if the optimised graph bends a checked odometry edge where its data
        constrains it (`_inconsistency_deg`), the loops are taken back and the graph
        restored. True when the graph changed."""
        added: list[tuple[int, int]] = []
        accepted: list[dict[str, Any]] = []
        saved: Snapshot | None = None  # the graph before this key frame's first loop
        for other in self.loop_candidates(kf):
            check, evidence = self.verify_loop(kf, other)
            self.loop_checks += 1
            self.loop_log.append(evidence)
            if not check.accepted:
                self.loops_rejected += 1
                self.ctx.log.debug(
                    "%s: loop %d->%d refused: %s", self.ctx.name, kf.index, other.index,
                    check.reason,
                )  # fmt: skip
                continue
            if saved is None:
                saved = self._snapshot()
            T = check.T_target_source
            info = edge_information(kf.cloud, other.cloud, self.params.loop_max_dist[-1], T)
            self.graph.edges.append(
                registration().PoseGraphEdge(kf.index, other.index, T, info, uncertain=True)
            )
            self.loops.append((kf.index, other.index))
            added.append((kf.index, other.index))
            accepted.append(evidence)
        if saved is None:
            return False
        self._optimise()
        worst = self._inconsistency_deg()
        if worst <= self.params.loop_agree_deg:
            return True
        self._roll_back(saved)  # the optimiser may have pruned older edges: all come back
        self.loops_reverted += len(added)
        for entry in accepted:
            entry["reverted"] = f"optimised graph bent an odometry edge by {worst:.1f} deg"
        return False

    def verify_loop(self, kf: KeyFrame, other: KeyFrame) -> tuple[Alignment, dict[str, Any]]:
        """A loop is accepted only if ICP fits, its correction is within the odometry's
        uncertainty since `other` (a bound growing with the rotation travelled), its
        alignment is well conditioned, and ICP from rotated starts finds no other answer
        as good (a symmetric body's false match is one of several)."""
        p = self.params
        guess = se3.inv(self.node_pose(other.index)) @ self.node_pose(kf.index)
        travel = kf.travel_deg - other.travel_deg
        bound = p.loop_max_correction_deg + p.loop_drift_fraction * travel
        check = self.align(kf, other, guess, p.loop_max_dist, (p.loop_max_correction_m, bound))
        evidence: dict[str, Any] = {
            "seq": kf.seq, "matched_seq": other.seq, "fitness": round(check.fitness, 4),
            "rmse_mm": round(1000 * check.rmse, 2), "correction_mm": round(1000 * check.correction_m, 1),
            "correction_deg": round(check.correction_deg, 2), "bound_deg": round(float(bound), 2),
        }  # fmt: skip
        if check.accepted:
            info = edge_information(
                kf.cloud, other.cloud, p.loop_max_dist[-1], check.T_target_source
            )
            weak = constraint(info, other.cloud, p.loop_degenerate_ratio)
            evidence["weakest_ratio"] = float(weak.values[0] / weak.values[-1])
            reason = ""
            if weak.degenerate:
                reason = f"ill-conditioned: {weak.weakest()} unconstrained"
            else:
                spread = alignment.rival_deg(
                    kf.cloud, other.cloud, guess, check, weak, p.loop_starts_deg,
                    p.loop_flip_starts, p.loop_max_dist,
                )  # fmt: skip
                evidence["rival_deg"] = round(spread, 2)
                if spread > p.loop_agree_deg:
                    reason = f"ambiguous: an answer {spread:.1f} deg away fits as well"
            if reason:
                check = dataclasses.replace(check, accepted=False, reason=reason)
        evidence["accepted"], evidence["reason"] = check.accepted, check.reason
        return check, evidence

    def _inconsistency_deg(self, edges: list[Any] | None = None) -> float:
        """The largest rotation by which the optimised graph departs from an odometry edge
        (of `edges`, the graph's own by default), counted only in the directions that edge's
        data constrains [deg]. With an anchored
        tracker the edges carrying its poses are the reference (a refined step's ICP roll
        is what they correct: on the upper stage, weighted 10 to 1 against the steps, they
        bent refined steps beyond `loop_agree_deg` and all 11 right loops were taken back)."""
        skip = self.unchecked | self.anchored
        if self.params.tracker_poses == "anchored":
            skip |= self.refined
        worst = 0.0
        for e in self.graph.edges if edges is None else edges:
            if e.uncertain or (e.source_node_id, e.target_node_id) in skip:
                continue
            T = se3.inv(self.node_pose(e.target_node_id)) @ self.node_pose(e.source_node_id)
            delta = se3.log(se3.inv(np.array(e.transformation)) @ T)
            kf = self.keyframes[e.target_node_id]
            c = constraint(np.array(e.information), kf.cloud, self.params.loop_degenerate_ratio)
            worst = max(worst, float(np.degrees(np.linalg.norm(c.project(delta)[3:]))))
        return worst

    def _optimise(self) -> None:
        """Levenberg-Marquardt with line-process pruning; counts loops the optimiser dropped."""
        import open3d as o3d

        t0 = time.perf_counter()
        p = self.params
        option = registration().GlobalOptimizationOption(
            max_correspondence_distance=self.params.loop_max_dist[-1],
            edge_prune_threshold=p.edge_prune_threshold,
            preference_loop_closure=p.preference_loop_closure,
            reference_node=0,
        )
        criteria = registration().GlobalOptimizationConvergenceCriteria()
        criteria.max_iteration = p.max_iterations
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            registration().global_optimization(
                self.graph, registration().GlobalOptimizationLevenbergMarquardt(), criteria, option
            )
        kept = {(e.source_node_id, e.target_node_id) for e in self.graph.edges}
        pruned = [lp for lp in self.loops if lp not in kept]
        self.loops_pruned += len(pruned)
        self.loops = [lp for lp in self.loops if lp in kept]
        self.optimisations += 1
        self.optimise_s += time.perf_counter() - t0

    # --- poses ----------------------------------------------------------------------------
    def node_pose(self, index: int) -> np.ndarray:
        """The current (corrected) T_map_keyframe of key frame `index`."""
        return np.array(self.graph.nodes[index].pose)

    def corrected_trajectory(self) -> list[Pose]:
        """Every frame's pose under the current graph.

        A frame between key frames k and k+1 gets the map correction (corrected pose times
        inverse odometry pose) blended from k's to k+1's by its position between them, so the
        trajectory has no step where a refined edge moved key frame k+1. A frame aligned to
        its key frame by ICP (`refine_frames`) simply rides on its key frame's pose.
        """
        first: dict[int, int] = {}  # key-frame index -> history index of its first frame
        for h, rec in enumerate(self.history):
            first.setdefault(rec.key, h)
        corrections = [self.node_pose(kf.index) @ se3.inv(kf.T_odom) for kf in self.keyframes]
        out = []
        for h, rec in enumerate(self.history):
            k = rec.key
            if k < 0:
                T = rec.T_key_frame
            elif rec.refined or k + 1 >= len(self.keyframes) or k + 1 not in first:
                T = self.node_pose(k) @ rec.T_key_frame
            else:
                alpha = (h - first[k]) / (first[k + 1] - first[k])
                C0, C1 = corrections[k], corrections[k + 1]
                C = C0 @ se3.exp(alpha * se3.log(se3.inv(C0) @ C1))
                T = C @ self.keyframes[k].T_odom @ rec.T_key_frame
            out.append(self._pose(rec.seq, rec.stamp, T, rec.gt_pose, rec.tracking_ok))
        return out

    @staticmethod
    def _pose(
        seq: int,
        stamp: float,
        T: np.ndarray,
        gt: np.ndarray | None,
        ok: bool = True,
        quality: float = float("nan"),
    ) -> Pose:
        return Pose(seq=seq, stamp=stamp, T=T, gt_pose=gt, tracking_ok=ok, quality=quality)

    def finish(self) -> Emitted:
        """The last tracked frame becomes a key frame (so the end of the run is aligned and
        loop-checked too); once a loop is closed the graph is refined and, if the refinement
        is kept, given the motion prior, each behind the post-check (`_checked`); with no loop
        kept, the tracker's motion where the clouds are weak if its errors cancel
        (`_tracker_where_weak`); then the whole corrected trajectory goes out on `trajectory`."""
        out: list[tuple[str, Any]] = []
        tail, self._tail = self._tail, None
        if tail is not None and self.keyframes:
            out += self._add_keyframe(tail, np.array(tail.pose, dtype=float))
            for rec in reversed(self.history):
                if rec.seq == tail.seq:
                    rec.key, rec.T_key_frame, rec.refined = len(self.keyframes) - 1, np.eye(4), True
                    break
        refined = False
        if self.params.refine_graph and self.loops:  # a closed loop: a consistent guess
            refined = self._checked(self._refine)
            if refined and self.params.motion_prior:  # fitted to refined poses, as measured
                self._checked(self._motion_prior)
            out += self._keyframe_poses()
        else:
            out += self._tracker_where_weak()
        trajectory = self.corrected_trajectory()
        if refined and self.params.refine_interpolate:  # measured on refined graphs only
            trajectory = self._between_key_frames(trajectory)
        out += [("trajectory", pose) for pose in trajectory]
        return out

    def close(self) -> None:
        """Drop the key frames' clouds once the trajectory is out (up to 10,000 points each):
        they are not held while the rest of the graph finishes."""
        for kf in self.keyframes:
            kf.cloud.clear()
        self._key_image = None

    def _between_key_frames(self, trajectory: list[Pose]) -> list[Pose]:
        """Frames between key frames on the geodesic between the refined key frames
        (`graph_refinement.between_key_frames`)."""
        stamps = np.array([p.stamp for p in trajectory])
        key_stamps = np.array([k.stamp for k in self.keyframes])
        key_poses = [self.node_pose(k.index) for k in self.keyframes]
        poses = graph_refinement.between_key_frames(stamps, key_stamps, key_poses)
        return [p if T is None else dataclasses.replace(p, T=T)
                for p, T in zip(trajectory, poses, strict=True)]  # fmt: skip

    def _refine(self) -> dict[str, Any]:
        """`graph_refinement.refine` with this graph's checked alignment and optimiser; its
        record, for `_checked`."""
        p = self.params
        self.refinement = graph_refinement.refine(
            self.graph, self._refine_pair, self._optimise, p.refine_angle_deg,
            p.refine_pairs_per_keyframe, p.refine_rounds, p.refine_min_move_deg,
        )  # fmt: skip
        return self.refinement.check

    def _checked(self, change: Callable[[], dict[str, Any] | None]) -> bool:
        """Apply an end-of-stream `change` of the graph (it returns the record to write the
        check into, None: it changed nothing), then the post-check, without ground truth: if
        the optimised graph now bends a checked odometry edge in the directions its data
        constrains by more than `loop_agree_deg` and more than before (`_inconsistency_deg`
        over the edges the graph had before the change, so the change's own edges do not
        judge it), the graph is restored as it was before; a motion prior that infers key
        frames' rotation (`inferred`) is not judged by edges that carry noise there. True when
        the change is kept."""
        saved = self._snapshot()
        before = self._inconsistency_deg()
        record = change()
        if record is None:
            return False
        after = self._inconsistency_deg(saved[1])  # the edges that were there before
        record["inconsistency_deg"] = [round(before, 3), round(after, 3)]
        # A prior that carries key frames observing no rotation is kept: the edges it bends
        # are the wrong ones (the sphere's 24 edges bent beyond 3 deg by the prior were
        # each wrong by as much against the truth: 13.0 deg on one 13.5 deg off)
        record["kept"] = bool(record.get("inferred")) or after <= max(
            before, self.params.loop_agree_deg
        )
        if not record["kept"]:
            self._roll_back(saved)
        return bool(record["kept"])

    def _snapshot(self) -> Snapshot:
        """Copies of the key frames' poses, the edges and the loops, for `_roll_back` (the
        graph's edge list hands out references into its own storage)."""
        edges = [registration().PoseGraphEdge(e) for e in self.graph.edges]
        poses = [self.node_pose(k.index) for k in self.keyframes]
        return poses, edges, list(self.loops), self.loops_pruned

    def _roll_back(self, saved: Snapshot) -> None:
        """The graph, its poses and its loops as `_snapshot` saved them."""
        poses, edges, self.loops, self.loops_pruned = saved
        self.graph.edges.clear()
        for e in edges:
            self.graph.edges.append(e)
        for node, T in zip(self.graph.nodes, poses, strict=True):
            node.pose = T

    def _keyframe_poses(self) -> list[tuple[str, Any]]:
        """Every key frame's current pose, for `keyframe_poses`."""
        return [
            ("keyframe_poses", self._pose(k.seq, k.stamp, self.node_pose(k.index), k.gt_pose))
            for k in self.keyframes
        ]

    def _motion_prior(self) -> dict[str, Any] | None:
        """Fit one constant twist to the refined graph (`motion_prior.fit`: started from the
        key frames whose own clouds constrain every direction, fitted to every edge, or to those
        within `prior_fit_gate_deg` of that start where some key frames are free), add
        edges carrying its relative poses between key frames up to `prior_span` apart in the
        directions their clouds leave weak (below `prior_claim_ratio`), weighted by the fit
        (`prior_weight` times `motion_prior.weight`: none beyond `prior_max_misfit_deg`, full
        when some key frames' clouds constrain no rotation at `prior_free_ratio`, reported as
        `inferred`), and optimise.
        Recorded in `self.prior` with its CPU, which it returns for `_checked` (None: no edge
        added)."""
        c0 = time.thread_time()
        record = self._add_motion_prior()
        if self.prior is not None:  # its cost: an information per key frame and per edge
            self.prior["cpu_s"] = round(time.thread_time() - c0, 3)
        return record

    def _add_motion_prior(self) -> dict[str, Any] | None:
        """`_motion_prior` without its clock."""
        p = self.params
        kfs = self.keyframes
        poses = [self.node_pose(k.index) for k in kfs]
        stamps = np.array([k.stamp for k in kfs])
        segments = np.array([k.segment for k in kfs])
        own = [self._own_information(k) for k in kfs]
        good = np.array([not constraint(i, k.cloud, p.prior_ratio).degenerate
                         for i, k in zip(own, kfs, strict=True)])  # fmt: skip
        # free: the weak directions span every rotation (the bare sphere's 35 key frames read
        # 0.657-0.669 as their rotation rows' smallest singular value; a flat face head-on,
        # three weak directions too, 0)
        free = np.array([not constraint(i, k.cloud, p.prior_free_ratio).observes_rotation(0.5)
                         for i, k in zip(own, kfs, strict=True)])  # fmt: skip
        edges = [(e.source_node_id, e.target_node_id, np.array(e.transformation),
                  np.array(e.information)) for e in self.graph.edges]  # fmt: skip
        # the edges gated only where some key frames observe no rotation (the sphere's
        # refinement pairs, 11-116 deg off): a 1 deg gate everywhere took cubesat 3.34 -> 2.96
        # mm but KISS-ICP's upper_stage 2.68 -> 3.25 (the 10 deg/s study replayed)
        gate = p.prior_fit_gate_deg if free.any() else None
        fit = motion_prior.fit(
            poses, stamps, good, segments, p.prior_span, p.prior_min_steps, edges, gate
        )
        self.prior = {"fit": None if fit is None else fit.summary(), "edges": 0}
        if fit is None:
            return None
        self.prior["inferred"] = motion_prior.inferred(free, stamps, fit)
        weight = motion_prior.weight(fit, free, p.prior_misfit_deg, p.prior_max_misfit_deg)
        self.prior["weight"] = round(weight, 4)
        if weight == 0:
            return None

        def claim(s: int, t: int, T: np.ndarray) -> np.ndarray | None:
            info = edge_information(kfs[s].cloud, kfs[t].cloud, p.edge_max_dist[-1], T)
            weak = constraint(info, kfs[t].cloud, p.prior_claim_ratio)
            if not weak.degenerate:
                return None
            return p.prior_weight * weight * unconstrained_only(info, weak)

        added = motion_prior.add_edges(self.graph, fit, stamps, segments, p.prior_span, claim)
        self.prior["edges"] = len(added)
        if not added:
            return None
        self._optimise()
        return self.prior

    def _own_information(self, kf: KeyFrame) -> np.ndarray:
        """The information of `kf`'s own cloud aligned onto itself: which directions its view
        constrains."""
        return edge_information(kf.cloud, kf.cloud, self.params.edge_max_dist[-1], np.eye(4))

    def _refine_pair(
        self, s: int, t: int, guess: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """GICP of key frame `s` onto `t` from `guess`, gated as an edge and refused beyond
        `refine_max_correction_deg`; its answer and information where the data constrains
        it (`_constrained`).

        Plane-to-plane rather than the stream's point-to-plane: on the cubesat's key-frame
        clouds (1 cm voxels, about 1,800 points) started at the ground truth, point-to-plane
        ICP moved pairs 15 deg apart by 0.56 deg on average, GICP by 0.17 (0.22 / 0.19 for
        neighbours)."""
        p = self.params
        src, dst = self.keyframes[s], self.keyframes[t]
        T, fitness, rmse = alignment.icp(
            src.cloud, dst.cloud, guess, p.refine_max_dist, generalized=True
        )
        gate = self._edge_gate(dst.cloud, p.edge_rmse_sigmas)
        _, turn = alignment.correction(guess, T, alignment.centroid(src.cloud))
        if fitness < gate.min_fitness or rmse > gate.max_rmse or turn > p.refine_max_correction_deg:
            return None
        return self._constrained(T, guess, src, dst)

    def summary(self) -> dict[str, Any]:
        n = self.frames_in
        return {
            "keyframes": len(self.keyframes),
            "edges": len(self.graph.edges),
            "edges_refined": len(self.refined),
            "edges_kept_tracker": len(self.unchecked),
            "edges_anchored": len(self.anchored),
            "frames_refined": self.frames_refined,
            "loop_checks": self.loop_checks,
            "loops_accepted": len(self.loops) + self.loops_pruned + self.loops_reverted,
            "loops_rejected": self.loops_rejected,
            "loops_pruned": self.loops_pruned,
            "loops_kept": len(self.loops),
            "loops_reverted": self.loops_reverted,
            "loop_log": self.loop_log,
            "optimisations": self.optimisations,
            "refinement": None if self.refinement is None else self.refinement.summary(),
            "motion_prior": self.prior,
            "tracker_steps": self.tracker_steps,
            "process_ms_mean": 1000 * self.process_s / n if n else None,
            "rate_hz": n / self.process_s if self.process_s else None,
            "cpu_rate_hz": n / self.process_cpu_s if self.process_cpu_s else None,
            "optimise_ms_mean": 1000 * self.optimise_s / self.optimisations
            if self.optimisations
            else None,
        }
