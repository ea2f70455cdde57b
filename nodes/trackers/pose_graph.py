"""Pose graph after any tracker: key frames, loop closure and global optimisation (dvo_slam's idea).

A tumbling target shows the same sides again every revolution, so the drift of frame-to-frame
odometry can be taken out by closing loops. Per tracked frame:

1. **Key frames** are chosen by motion (rotation / translation since the last key frame) and
   by overlap (share of the frame's pixels that reproject onto the last key frame's depth).
2. **Odometry edges** join consecutive key frames: the tracker's relative pose, optionally
   refined by point-to-plane ICP between the two key frames' clouds (dense key frame to key
   frame alignment drifts far less than chaining hundreds of frame-to-frame steps), with the
   information matrix from the aligned clouds. A few more **local edges** join a new key frame
   to the ones before the previous. Every other frame is aligned to its key frame by one
   point-to-plane ICP (`refine_frames`), so it rides on its key frame's pose instead of
   carrying the tracker's frame-to-frame noise.
3. **Loop candidates**: key frames whose viewing direction in the map frame is within
   `loop_angle_deg` of the new key frame's (the target shows that side again) and which are
   at least `loop_min_travel_deg` of accumulated rotation back (not recent). Each is
   confirmed by multi-scale point-to-plane ICP against that key frame's cloud and accepted
   only with enough fitness, a small RMSE and a correction of the predicted pose within
   bounds; a rotated copy of another side does not pass.
4. After a new loop edge the graph is optimised with Open3D's `global_optimization`
   (Levenberg-Marquardt, line process pruning of bad loops), and the corrected key-frame
   poses are published on `keyframe_poses`.

Outputs: `poses` / `frames` for each frame, corrected with the latest graph (the frame's
odometry relative to its key frame, applied to the key frame's corrected pose); `keyframes`
(each new key frame with its images, for the `keyframe_tsdf` mapper); `keyframe_poses` (the
corrected pose of every key frame, `seq` = the key frame's seq, after each optimisation);
`trajectory` (at the end of the stream: every frame's pose under the final graph, for
trajectory writers and the evaluator; the last frame is made a key frame first, so the end of
the run is aligned and loop-checked too).

Cost: per frame one small ICP; per key frame the clouds, up to 1 + `local_edges` edge ICPs
and `loop_candidates` multi-scale loop ICPs; an optimisation only after a new loop edge.
Memory: one down-sampled cloud per key frame (the images go to the mapper).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import Field

from rvdslam.nodes.lib import degeneracy, se3
from rvdslam.nodes.lib.messages import Pose, PosedFrame, RGBDFrame
from rvdslam.nodes.lib.serial import open3d_serial
from rvdslam.runtime.node import Emitted, Params, Processor

if TYPE_CHECKING:
    import open3d as o3d


def _reg() -> Any:
    """Open3D's registration module, imported on first use: `rvdslam check` and `rvdslam
    nodes` load this module without Open3D (about 1 s of CPU to import)."""
    import open3d as o3d

    return o3d.pipelines.registration


class PoseGraphParams(Params):
    keyframe_deg: float = Field(
        5.0, gt=0, le=90, description="new key frame after this rotation since the last [deg]"
    )
    keyframe_m: float = Field(
        0.2, gt=0, description="new key frame after this translation since the last [m]"
    )
    keyframe_overlap: float = Field(
        0.7, ge=0, le=1, description="new key frame when the overlap with the last drops below"
    )
    voxel_size: float = Field(
        0.01, gt=0, le=0.1, description="key-frame cloud voxel size for ICP [m]"
    )
    pixel_stride: int = Field(
        2, ge=1, le=16, description="back-project every n-th pixel for key-frame clouds [px]"
    )
    depth_max: float = Field(3.0, gt=0, description="depth beyond this is ignored [m]")
    refine_edges: bool = Field(
        True, description="refine odometry edges by key frame to key frame ICP"
    )
    edge_max_dist: list[float] = Field(
        [0.05, 0.02],
        min_length=1,
        description="ICP correspondence distances for odometry edges, coarse to fine [m]",
    )
    edge_max_correction_m: float = Field(
        0.1, gt=0, description="an edge refinement moving the tracker's guess more is refused [m]"
    )
    edge_max_correction_deg: float = Field(
        10.0, gt=0, description="... or rotating it more than this [deg]"
    )
    refine_frames: bool = Field(
        True, description="align every frame to its key frame by ICP (off: tracker's relative pose)"
    )
    local_edges: int = Field(
        2, ge=0, le=10, description="extra edges to the key frames before the previous [1]"
    )
    loop_angle_deg: float = Field(
        25.0, gt=0, le=90, description="loop candidate: viewing directions within this [deg]"
    )
    loop_min_travel_deg: float = Field(
        90.0, ge=0, description="loop candidate: at least this much rotation travelled since [deg]"
    )
    loop_candidates: int = Field(
        2, ge=1, le=10, description="loop candidates checked per key frame (closest first) [1]"
    )
    loop_max_dist: list[float] = Field(
        [0.08, 0.04, 0.02],
        min_length=1,
        description="loop ICP correspondence distances, coarse to fine [m]",
    )
    loop_min_fitness: float = Field(
        0.4, ge=0, le=1, description="loop accepted when ICP fitness (finest level) is at least"
    )
    loop_max_rmse: float = Field(
        0.008, gt=0, description="loop accepted when ICP inlier RMSE is at most [m]"
    )
    loop_max_correction_m: float = Field(
        0.3, gt=0, description="loop refused when ICP moves the predicted pose more [m]"
    )
    loop_max_correction_deg: float = Field(
        5.0,
        gt=0,
        description="loop refused when ICP rotates the predicted pose more than this plus "
        "`loop_drift_fraction` of the rotation travelled since the matched key frame [deg]",
    )
    # Issue 12: true loops on the stage needed 29 deg after one revolution of degenerate
    # odometry; 0.1 of the travel (36 deg a revolution) admits them where 20 deg did not.
    loop_drift_fraction: float = Field(
        0.1, ge=0, le=1, description="odometry rotation drift allowed per degree travelled [1]"
    )
    loop_degenerate_ratio: float = Field(
        3e-3,
        ge=0,
        lt=1,
        description="loop refused when its alignment's weakest direction carries less than "
        "this fraction of the strongest's information (ill-conditioned) [1]",
    )
    loop_starts_deg: list[float] = Field(
        [-60.0, 60.0],
        description="corroboration: ICP again from the guess turned this much about the "
        "target's view axis; a different answer as good as the first is ambiguity [deg]",
    )
    loop_flip_starts: bool = Field(
        True,
        description="corroboration: also from the guess turned 180 deg about each principal "
        "axis of the matched cloud (a near-symmetric body's mirror-like match)",
    )
    loop_agree_deg: float = Field(
        3.0, gt=0, description="corroboration: answers within this agree [deg]"
    )
    edge_prune_threshold: float = Field(
        0.25, gt=0, lt=1, description="optimiser: loop edges with line-process weight below go"
    )
    preference_loop_closure: float = Field(
        2.0, ge=0, description="optimiser: weight of loop edges against odometry edges"
    )
    max_iterations: int = Field(100, ge=1, description="optimiser iterations [1]")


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


@dataclass
class LoopCheck:
    """The outcome of aligning a key frame against a loop candidate."""

    accepted: bool
    T_target_source: np.ndarray
    fitness: float
    rmse: float
    correction_m: float
    correction_deg: float
    reason: str = ""


def backproject(frame: RGBDFrame, stride: int, depth_max: float) -> np.ndarray:
    """Nx3 points in the camera frame of every `stride`-th valid pixel [m]."""
    z = frame.depth[::stride, ::stride].astype(np.float32) / np.float32(frame.depth_scale)
    v, u = np.nonzero((z > 0) & (z < depth_max))
    z = z[v, u]
    x = (u * stride - frame.cx) / frame.fx * z
    y = (v * stride - frame.cy) / frame.fy * z
    return np.stack([x, y, z], axis=1).astype(np.float64)


def keyframe_cloud(frame: RGBDFrame, p: PoseGraphParams) -> o3d.geometry.PointCloud:
    """The key frame's down-sampled cloud with normals facing the camera."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(
        o3d.utility.Vector3dVector(backproject(frame, p.pixel_stride, p.depth_max))
    )
    pcd = pcd.voxel_down_sample(p.voxel_size)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * p.voxel_size, max_nn=20))
    pcd.orient_normals_towards_camera_location(np.zeros(3))
    return pcd


def overlap(frame: RGBDFrame, key: RGBDFrame, T_key_frame: np.ndarray, tol: float = 0.02) -> float:
    """Share of the frame's valid pixels (every 4th) that land on the key frame's surface."""
    pts = backproject(frame, 4, 10.0)
    if len(pts) == 0:
        return 0.0
    q = pts @ T_key_frame[:3, :3].T + T_key_frame[:3, 3]
    z = q[:, 2]
    front = z > 1e-3
    u = np.rint(q[front, 0] / z[front] * key.fx + key.cx).astype(int)
    v = np.rint(q[front, 1] / z[front] * key.fy + key.cy).astype(int)
    inside = (u >= 0) & (u < key.width) & (v >= 0) & (v < key.height)
    zk = key.depth[v[inside], u[inside]].astype(np.float64) / key.depth_scale
    hit = (zk > 0) & (np.abs(zk - z[front][inside]) < tol)
    return float(np.count_nonzero(hit)) / len(pts)


def edge_information(
    source: o3d.geometry.PointCloud, target: o3d.geometry.PointCloud, max_dist: float, T: np.ndarray
) -> np.ndarray:
    """6x6 information of an alignment, in Open3D's order (rx ry rz x y z), point-to-plane.

    Open3D's `get_information_matrix_from_point_clouds` is point-to-point: it said a disc's
    roll was constrained (issue 12: four edges wrong by 29 deg in all). This one sums J^T W J
    with J = [q x n, n] over the source points q (in the target frame) within `max_dist` of a
    target point with normal n, W the depth noise's inverse variance relative to that at 1 m
    (so its scale stays Open3D's); a floor of 1e-6 of the largest eigenvalue keeps it
    invertible.
    """
    from scipy.spatial import cKDTree

    q = np.asarray(source.points) @ T[:3, :3].T + T[:3, 3]
    dist, idx = cKDTree(np.asarray(target.points)).query(q, k=1, distance_upper_bound=max_dist)
    hit = np.isfinite(dist)
    n = np.asarray(target.normals)[idx[hit]]
    H = degeneracy.point_to_plane_information(q[hit], n) * degeneracy.axial_noise_m(1.0) ** 2
    H = H[np.ix_([3, 4, 5, 0, 1, 2], [3, 4, 5, 0, 1, 2])]
    return H + 1e-6 * max(float(np.linalg.eigvalsh(H)[-1]), 1e-12) * np.eye(6)


def _constraint(info_o3d: np.ndarray, cloud: o3d.geometry.PointCloud, ratio: float) -> Any:
    """`degeneracy.analyse` of an Open3D-ordered information matrix about `cloud`'s centroid."""
    order = [3, 4, 5, 0, 1, 2]  # (rx ry rz x y z) -> (x y z rx ry rz)
    info = info_o3d[np.ix_(order, order)]
    pts = np.asarray(cloud.points)
    c = pts.mean(axis=0)
    lever = float(np.sqrt(np.mean(np.sum((pts - c) ** 2, axis=1))))
    return degeneracy.analyse(info, c, lever, ratio)


def correction(T_guess: np.ndarray, T: np.ndarray) -> tuple[float, float]:
    """How far `T` is from `T_guess`: translation [m] and rotation [deg]."""
    D = se3.inv(T_guess) @ T
    return float(np.linalg.norm(D[:3, 3])), float(np.degrees(se3.rotation_angle(D)))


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
        self.graph = _reg().PoseGraph()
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
        self.edges_refined = 0
        self.edges_kept_tracker = 0
        self.process_s = 0.0
        self.optimise_s = 0.0
        self.frames_in = 0
        self._key_image: RGBDFrame | None = None  # the newest key frame's images
        self._tail: PosedFrame | None = None  # the last tracked frame if not a key frame

    # --- per frame ------------------------------------------------------------------------
    def process(self, port: str, msg: PosedFrame) -> Emitted:
        t0 = time.perf_counter()
        self.frames_in += 1
        T_odom = np.array(msg.pose, dtype=float)
        out: list[tuple[str, Any]] = []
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
                if check.accepted:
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
            and overlap(msg, self._key_image, T_kf_frame) < p.keyframe_overlap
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
        cloud = keyframe_cloud(frame, p)
        travel = 0.0  # summed key frame to key frame, so per-frame jitter does not add up
        if self.keyframes:
            prev = self.keyframes[-1]
            step = np.degrees(se3.rotation_angle(se3.inv(prev.T_odom) @ T_odom))
            travel = prev.travel_deg + step
        kf = KeyFrame(index, msg.seq, msg.stamp, msg.gt_pose, T_odom, cloud, travel)
        self._key_image = frame
        if index == 0:
            self.graph.nodes.append(_reg().PoseGraphNode(T_odom.copy()))
        else:
            prev = self.keyframes[-1]
            T_prev_kf = self._edge(kf, prev)
            self.graph.nodes.append(_reg().PoseGraphNode(self.node_pose(prev.index) @ T_prev_kf))
            for older in self.keyframes[-1 - p.local_edges : -1]:
                self._local_edge(kf, older)
        self.keyframes.append(kf)
        out: list[tuple[str, Any]] = []
        if index > 0 and self._close_loops(kf):
            self._optimise()
            out += [
                (
                    "keyframe_poses",
                    self._pose(k.seq, k.stamp, self.node_pose(k.index), k.gt_pose),
                )
                for k in self.keyframes
            ]
        fields = {f.name: getattr(frame, f.name) for f in dataclasses.fields(RGBDFrame)}
        out.append(("keyframes", PosedFrame(**fields, pose=self.node_pose(index))))
        return out

    # --- edges ----------------------------------------------------------------------------
    def _edge(self, kf: KeyFrame, prev: KeyFrame) -> np.ndarray:
        """Add the odometry edge prev <- kf; returns T_prev_kf."""
        p = self.params
        guess = se3.inv(prev.T_odom) @ kf.T_odom
        T = guess
        if p.refine_edges:
            check = self.align(kf, prev, guess, p.edge_max_dist)
            if check.accepted:
                T = check.T_target_source
                self.edges_refined += 1
            else:
                self.edges_kept_tracker += 1
        info = edge_information(kf.cloud, prev.cloud, p.edge_max_dist[-1], T)
        self.graph.edges.append(
            _reg().PoseGraphEdge(kf.index, prev.index, T, info, uncertain=False)
        )
        return T

    def _local_edge(self, kf: KeyFrame, older: KeyFrame) -> None:
        """A checked extra edge to a recent key frame (uncertain: the optimiser may prune it)."""
        guess = se3.inv(self.node_pose(older.index)) @ self.node_pose(kf.index)
        check = self.align(kf, older, guess, self.params.edge_max_dist)
        if check.accepted:
            info = edge_information(
                kf.cloud, older.cloud, self.params.edge_max_dist[-1], check.T_target_source
            )
            self.graph.edges.append(
                _reg().PoseGraphEdge(
                    kf.index, older.index, check.T_target_source, info, uncertain=True
                )
            )

    def align(
        self,
        source: KeyFrame,
        target: KeyFrame,
        guess: np.ndarray,
        distances: list[float],
        bounds: tuple[float, float] | None = None,
    ) -> LoopCheck:
        """Multi-scale point-to-plane ICP of `source` onto `target` from `guess`, gated by
        fitness, RMSE and the size of the correction (`bounds` [m, deg]; the edge bounds by
        default)."""
        p = self.params
        T = guess
        r = None
        with open3d_serial():  # repeatable sums
            for d in distances:
                r = _reg().registration_icp(
                    source.cloud,
                    target.cloud,
                    d,
                    T,
                    _reg().TransformationEstimationPointToPlane(),
                    _reg().ICPConvergenceCriteria(max_iteration=30),
                )
                T = np.array(r.transformation)
        assert r is not None
        dm, dd = correction(guess, T)
        reason = ""
        if r.fitness < p.loop_min_fitness:
            reason = f"fitness {r.fitness:.2f} < {p.loop_min_fitness}"
        elif r.inlier_rmse > p.loop_max_rmse:
            reason = f"rmse {r.inlier_rmse * 1000:.1f} mm > {p.loop_max_rmse * 1000:.1f} mm"
        max_m, max_deg = bounds or (p.edge_max_correction_m, p.edge_max_correction_deg)
        if not reason and (dm > max_m or dd > max_deg):
            reason = f"correction {dm * 1000:.0f} mm {dd:.1f} deg beyond {max_deg:.1f} deg"
        return LoopCheck(not reason, T, float(r.fitness), float(r.inlier_rmse), dm, dd, reason)

    def align_frame(self, frame: RGBDFrame, kf: KeyFrame, guess: np.ndarray) -> LoopCheck:
        """One-scale point-to-plane ICP of a frame's sparse points onto its key frame's cloud."""
        import open3d as o3d

        p = self.params
        pts = backproject(frame, 2 * p.pixel_stride, p.depth_max)
        source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        r = _reg().registration_icp(
            source,
            kf.cloud,
            p.edge_max_dist[-1],
            guess,
            _reg().TransformationEstimationPointToPlane(),
            _reg().ICPConvergenceCriteria(max_iteration=15),
        )
        T = np.array(r.transformation)
        dm, dd = correction(guess, T)
        ok = (
            r.fitness >= p.loop_min_fitness
            and r.inlier_rmse <= p.loop_max_rmse
            and dm <= p.edge_max_correction_m
            and dd <= p.edge_max_correction_deg
        )
        return LoopCheck(ok, T, float(r.fitness), float(r.inlier_rmse), dm, dd)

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
        optimise; if the optimised graph bends an odometry edge where its data constrains it
        (`_consistent`), the loops are taken back and the graph restored."""
        added: list[tuple[int, int]] = []
        before = ([np.array(n.pose) for n in self.graph.nodes], len(self.graph.edges))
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
            info = edge_information(
                kf.cloud, other.cloud, self.params.loop_max_dist[-1], check.T_target_source
            )
            self.graph.edges.append(
                _reg().PoseGraphEdge(
                    kf.index, other.index, check.T_target_source, info, uncertain=True
                )
            )
            self.loops.append((kf.index, other.index))
            added.append((kf.index, other.index))
        if not added:
            return False
        self._optimise()
        worst = self._inconsistency_deg()
        if worst > self.params.loop_agree_deg:
            self._restore(before, added, worst)
        return True

    def verify_loop(self, kf: KeyFrame, other: KeyFrame) -> tuple[LoopCheck, dict[str, Any]]:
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
            constraint = _constraint(info, other.cloud, p.loop_degenerate_ratio)
            evidence["weakest_ratio"] = float(constraint.values[0] / constraint.values[-1])
            reason = ""
            if constraint.degenerate:
                reason = f"ill-conditioned: {constraint.weakest()} unconstrained"
            else:
                spread = self._rival_deg(kf, other, guess, check, constraint)
                evidence["rival_deg"] = round(spread, 2)
                if spread > p.loop_agree_deg:
                    reason = f"ambiguous: an answer {spread:.1f} deg away fits as well"
            if reason:
                check = dataclasses.replace(check, accepted=False, reason=reason)
        evidence["accepted"], evidence["reason"] = check.accepted, check.reason
        return check, evidence

    def _rival_deg(
        self, kf: KeyFrame, other: KeyFrame, guess: np.ndarray, check: LoopCheck, c: Any
    ) -> float:
        """The largest angle from the loop's answer to an answer ICP finds as well (fitness
        within 5 %, RMSE within 5 %) from the guess turned about the alignment's weakest
        rotation axis (the first eigen-direction, weakest first, that is mostly rotation)
        through the view's centroid by each of `loop_starts_deg`, and by 180 deg about each
        principal axis of the matched cloud (`loop_flip_starts`). On the upper stage a
        revolution apart, a view matched against the one half a turn away (its end-over-end
        mirror) passed fitness 0.82, RMSE 6.3 mm, a 7.6 deg correction and the conditioning
        test, wrong by 180 deg; the flipped starts are what exposes it."""
        rotational = [j for j in range(6) if np.linalg.norm(c.vectors[3:, j]) > 0.5]
        axis = c.vectors[3:, rotational[0]] if rotational else np.array([0.0, 0.0, 1.0])
        axis = axis / np.linalg.norm(axis)
        starts = [np.radians(a) * axis for a in self.params.loop_starts_deg]
        if self.params.loop_flip_starts:
            pts = np.asarray(other.cloud.points)
            _, _, principal = np.linalg.svd(pts - pts.mean(axis=0), full_matrices=False)
            starts += [np.pi * v for v in principal]
        pivot = se3.make(t=c.pivot)
        worst = 0.0
        for rotvec in starts:
            turn = pivot @ se3.make(se3.rotation_from_rotvec(rotvec)) @ se3.inv(pivot)
            alt = self.align(kf, other, turn @ guess, self.params.loop_max_dist, (np.inf, np.inf))
            if alt.fitness >= 0.95 * check.fitness and alt.rmse <= 1.05 * check.rmse:
                worst = max(worst, correction(check.T_target_source, alt.T_target_source)[1])
        return worst

    def _inconsistency_deg(self) -> float:
        """The largest rotation by which the optimised graph departs from an odometry edge,
        counted only in the directions that edge's data constrains [deg]."""
        worst = 0.0
        for e in self.graph.edges:
            if e.uncertain:
                continue
            T = se3.inv(self.node_pose(e.target_node_id)) @ self.node_pose(e.source_node_id)
            delta = se3.log(se3.inv(np.array(e.transformation)) @ T)
            kf = self.keyframes[e.target_node_id]
            c = _constraint(np.array(e.information), kf.cloud, self.params.loop_degenerate_ratio)
            worst = max(worst, float(np.degrees(np.linalg.norm(c.project(delta)[3:]))))
        return worst

    def _restore(
        self, before: tuple[list[np.ndarray], int], added: list[tuple[int, int]], worst: float
    ) -> None:
        """Take this key frame's loops back and restore the graph as it was before them."""
        poses, n_edges = before
        edges = [e for e in self.graph.edges][:n_edges]
        self.graph.edges.clear()
        for e in edges:
            self.graph.edges.append(e)
        for node, T in zip(self.graph.nodes, poses, strict=False):
            node.pose = T
        self.loops = [lp for lp in self.loops if lp not in added]
        self.loops_reverted += len(added)
        for entry in self.loop_log[-len(added) :]:
            entry["reverted"] = f"optimised graph bent an odometry edge by {worst:.1f} deg"

    def _optimise(self) -> None:
        """Levenberg-Marquardt with line-process pruning; counts loops the optimiser dropped."""
        import open3d as o3d

        t0 = time.perf_counter()
        p = self.params
        option = _reg().GlobalOptimizationOption(
            max_correspondence_distance=self.params.loop_max_dist[-1],
            edge_prune_threshold=p.edge_prune_threshold,
            preference_loop_closure=p.preference_loop_closure,
            reference_node=0,
        )
        criteria = _reg().GlobalOptimizationConvergenceCriteria()
        criteria.max_iteration = p.max_iterations
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            _reg().global_optimization(
                self.graph, _reg().GlobalOptimizationLevenbergMarquardt(), criteria, option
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
        loop-checked too), then the whole corrected trajectory goes out on `trajectory`."""
        out: list[tuple[str, Any]] = []
        tail, self._tail = self._tail, None
        if tail is not None and self.keyframes:
            out += self._add_keyframe(tail, np.array(tail.pose, dtype=float))
            for rec in reversed(self.history):
                if rec.seq == tail.seq:
                    rec.key, rec.T_key_frame, rec.refined = len(self.keyframes) - 1, np.eye(4), True
                    break
        out += [("trajectory", pose) for pose in self.corrected_trajectory()]
        return out

    def summary(self) -> dict[str, Any]:
        n = self.frames_in
        return {
            "keyframes": len(self.keyframes),
            "edges": len(self.graph.edges),
            "edges_refined": self.edges_refined,
            "edges_kept_tracker": self.edges_kept_tracker,
            "frames_refined": self.frames_refined,
            "loop_checks": self.loop_checks,
            "loops_accepted": len(self.loops) + self.loops_pruned + self.loops_reverted,
            "loops_rejected": self.loops_rejected,
            "loops_pruned": self.loops_pruned,
            "loops_kept": len(self.loops),
            "loops_reverted": self.loops_reverted,
            "loop_log": self.loop_log,
            "optimisations": self.optimisations,
            "process_ms_mean": 1000 * self.process_s / n if n else None,
            "rate_hz": n / self.process_s if self.process_s else None,
            "optimise_ms_mean": 1000 * self.optimise_s / self.optimisations
            if self.optimisations
            else None,
        }
