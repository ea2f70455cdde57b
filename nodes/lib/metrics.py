"""Trajectory and mesh metrics: ATE, RPE, end drift, tracking loss, accuracy, completeness.

Plain numpy/scipy (plus Open3D's `RaycastingScene` for point-to-surface distances), readable
without any SLAM library. Conventions follow the TUM RGB-D benchmark as the `evo` package
implements it (tests cross-check against evo to 1e-6):

- association: for every stamp of the shorter trajectory, the nearest stamp of the longer one
  within `max_gap_s` (ties go to the earlier stamp), exactly `evo.core.sync.associate_trajectories`;
- alignment: Umeyama's least-squares fit of the estimated positions onto the reference ones,
  SE(3) (rigid) or Sim(3) (with scale); aligned pose = T_align @ scaled pose;
- ATE: the translational distance between aligned estimated and reference positions;
- RPE: E_i = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j) over pairs (i, j) a delta apart (frames or seconds),
  error = |t(E_i)| [m] and the angle of R(E_i) [deg];
- end drift: the same E for the pair (first, last), i.e. how far the estimated motion over the
  whole run (for a tumbling target: one revolution) is from the true one.

Every result is a small dataclass with `to_dict()`, ready for summary.json.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from rvdslam.nodes.lib import se3

Alignment = Literal["se3", "sim3", "origin", "none"]


# --- results -------------------------------------------------------------------------------------
@dataclass
class _Result:
    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict: numpy scalars become floats, NaN None, nested results dicts."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, _Result):
                v = v.to_dict()
            elif isinstance(v, np.ndarray):
                v = v.tolist()
            elif isinstance(v, np.generic):
                v = v.item()
            if isinstance(v, float) and not np.isfinite(v):
                v = None  # strict JSON: NaN (nothing to measure) becomes null
            out[f.name] = v
        return out


@dataclass
class Stats(_Result):
    """Summary statistics of an error series, as evo reports them (std is the population std)."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    count: int

    @classmethod
    def of(cls, errors: np.ndarray) -> Stats:
        e = np.asarray(errors, dtype=float)
        if e.size == 0:
            nan = float("nan")
            return cls(nan, nan, nan, nan, nan, nan, 0)
        return cls(
            rmse=float(np.sqrt(np.mean(e**2))),
            mean=float(np.mean(e)),
            median=float(np.median(e)),
            std=float(np.std(e)),
            min=float(np.min(e)),
            max=float(np.max(e)),
            count=int(e.size),
        )


@dataclass
class AlignmentResult(_Result):
    """T_ref_est (4x4, rigid) and scale c: an aligned pose is T @ P with P's translation x c."""

    method: str
    T: np.ndarray
    scale: float = 1.0

    def apply(self, poses: np.ndarray) -> np.ndarray:
        """Aligned copies of (N,4,4) estimated poses."""
        P = np.array(poses, dtype=float, copy=True)
        P[:, :3, 3] *= self.scale
        return self.T @ P

    def apply_points(self, points: np.ndarray) -> np.ndarray:
        """Aligned copies of (N,3) points given in the estimate's frame."""
        p = np.asarray(points, dtype=float) * self.scale
        return p @ self.T[:3, :3].T + self.T[:3, 3]


@dataclass
class ATEResult(_Result):
    """Absolute trajectory error [m] after alignment."""

    alignment: AlignmentResult
    trans_m: Stats


@dataclass
class RPEResult(_Result):
    """Relative pose error over pairs a delta apart: translation [m], rotation [deg]."""

    delta: float
    delta_unit: str
    pairs: int
    trans_m: Stats
    rot_deg: Stats


@dataclass
class DriftResult(_Result):
    """Error of the estimated first->last relative pose against the true one."""

    trans_m: float
    rot_deg: float
    gt_path_m: float  # true path length, for context
    gt_rot_deg: float  # true rotation first->last, for context
    duration_s: float


@dataclass
class TrackingResult(_Result):
    """How many frames a tracker reported lost."""

    frames: int
    lost: int
    lost_fraction: float


@dataclass
class ReconstructionResult(_Result):
    """Mesh accuracy (estimate -> ground-truth surface) and completeness (the reverse) [m]."""

    accuracy_median_m: float
    accuracy_p95_m: float
    accuracy_mean_m: float
    completeness: float  # share of ground-truth surface samples within tolerance of the estimate
    precision: float  # share of estimate samples within tolerance of the ground truth
    fscore: float
    tolerance_m: float
    est_samples: int
    gt_samples: int


def relative_errors(
    ref: np.ndarray, est: np.ndarray, pairs: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Translation [m] and rotation [deg] of E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j) for index pairs."""
    i, j = pairs[:, 0], pairs[:, 1]
    Q_rel = se3.inv(ref[i]) @ ref[j]
    P_rel = se3.inv(est[i]) @ est[j]
    E = se3.inv(Q_rel) @ P_rel
    return np.linalg.norm(E[:, :3, 3], axis=1), np.degrees(se3.rotation_angle(E))


# --- association ---------------------------------------------------------------------------------
def match_stamps(
    stamps_ref: np.ndarray, stamps_est: np.ndarray, max_gap_s: float = 0.02
) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays (into ref, into est) of pairs matched by nearest timestamp within max_gap_s.

    The shorter list is walked and each stamp takes its nearest neighbour in the longer one
    (ties: the earlier one), as evo does; a stamp of the longer list may be used twice when
    the shorter one is denser locally. Stamps of the longer list must be sorted.
    """
    a = np.asarray(stamps_ref, dtype=float)
    b = np.asarray(stamps_est, dtype=float)
    swap = b.size > a.size
    short, long_ = (a, b) if not swap else (b, a)
    if short.size == 0 or long_.size == 0:
        empty = np.zeros(0, dtype=int)
        return empty, empty
    if np.any(np.diff(long_) < 0):
        raise ValueError("timestamps must be sorted")
    k = np.clip(np.searchsorted(long_, short, side="right"), 0, long_.size - 1)
    diff_ub = long_[k] - short
    diff_lb = np.where(k > 0, short - long_[np.maximum(k - 1, 0)], np.inf)
    take_ub = (diff_ub <= max_gap_s) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= max_gap_s) & (diff_lb <= diff_ub)
    in_range = (short >= long_[0] - max_gap_s) & (short <= long_[-1] + max_gap_s)
    ok = (take_ub | take_lb) & in_range
    idx_short = np.nonzero(ok)[0]
    idx_long = np.where(take_ub, k, k - 1)[ok]
    return (idx_short, idx_long) if not swap else (idx_long, idx_short)


# --- alignment -----------------------------------------------------------------------------------
def umeyama(x: np.ndarray, y: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, float]:
    """Least-squares T (4x4) and scale c with y ~ c R x + t, for (N,3) point sets (Umeyama 1991).

    Raises ValueError when the points are degenerate (fewer than 3 non-collinear).
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 3:
        raise ValueError("umeyama needs two (N,3) arrays of the same shape")
    n = x.shape[0]
    mx, my = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mx, y - my
    var_x = float(np.sum(xc**2)) / n
    cov = yc.T @ xc / n
    U, d, Vt = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < 2:
        raise ValueError("degenerate point sets: Umeyama alignment is not possible")
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    c = float(np.trace(np.diag(d) @ S) / var_x) if with_scale else 1.0
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = my - c * R @ mx
    return T, c


def align(ref: np.ndarray, est: np.ndarray, method: Alignment = "se3") -> AlignmentResult:
    """Alignment of associated (N,4,4) estimated poses onto reference ones.

    se3 / sim3: Umeyama on the positions; origin: the first poses coincide; none: identity.
    When Umeyama is degenerate (e.g. a camera that barely moved), falls back to origin and
    says so in `method`.
    """
    if method in ("se3", "sim3"):
        try:
            T, c = umeyama(est[:, :3, 3], ref[:, :3, 3], with_scale=method == "sim3")
            return AlignmentResult(method, T, c)
        except ValueError:
            return AlignmentResult("origin (umeyama degenerate)", ref[0] @ se3.inv(est[0]), 1.0)
    if method == "origin":
        return AlignmentResult("origin", ref[0] @ se3.inv(est[0]), 1.0)
    if method == "none":
        return AlignmentResult("none", np.eye(4), 1.0)
    raise ValueError(f"unknown alignment {method!r} (se3, sim3, origin, none)")


# --- trajectory metrics --------------------------------------------------------------------------
def ate(ref: np.ndarray, est: np.ndarray, alignment: Alignment = "se3") -> ATEResult:
    """Absolute trajectory error of associated (N,4,4) poses after alignment."""
    al = align(ref, est, alignment)
    aligned = al.apply(est)
    err = np.linalg.norm(aligned[:, :3, 3] - ref[:, :3, 3], axis=1)
    return ATEResult(al, Stats.of(err))


def pairs_by_frames(n: int, delta: int, all_pairs: bool = False) -> np.ndarray:
    """(i, i + delta) index pairs: consecutive non-overlapping (evo's default) or all."""
    if delta < 1:
        raise ValueError("delta must be at least 1 frame")
    if all_pairs:
        i = np.arange(max(n - delta, 0))
        return np.stack([i, i + delta], axis=1)
    ids = np.arange(0, n, delta)
    return np.stack([ids[:-1], ids[1:]], axis=1)


def _partner(t: np.ndarray, i: int, delta_s: float, tol: float) -> int | None:
    """Index j > i whose stamp is nearest to t[i] + delta_s, if within tol of it."""
    k = int(np.searchsorted(t, t[i] + delta_s))
    cands = [c for c in (k - 1, k) if i < c < len(t)]
    if not cands:
        return None
    best = min(cands, key=lambda c: abs(t[c] - t[i] - delta_s))
    return best if abs(t[best] - t[i] - delta_s) <= tol else None


def pairs_by_time(
    stamps: np.ndarray, delta_s: float, rel_tol: float = 0.05, all_pairs: bool = False
) -> np.ndarray:
    """Index pairs (i, j) with stamp j nearest to stamp i + delta_s (within rel_tol * delta_s).

    all_pairs: one pair per start frame i (as TUM's evaluate_rpe.py); otherwise consecutive
    non-overlapping pairs, each starting where the previous ended (as evo's frame deltas).
    """
    t = np.asarray(stamps, dtype=float)
    if delta_s <= 0:
        raise ValueError("delta_s must be positive")
    tol = rel_tol * delta_s
    pairs: list[tuple[int, int]] = []
    if all_pairs:
        for i in range(len(t) - 1):
            j = _partner(t, i, delta_s, tol)
            if j is not None:
                pairs.append((i, j))
    else:
        i = 0
        while (j := _partner(t, i, delta_s, tol)) is not None:
            pairs.append((i, j))
            i = j
    return np.array(pairs, dtype=int).reshape(-1, 2)


def rpe(
    ref: np.ndarray,
    est: np.ndarray,
    delta: float = 1,
    delta_unit: Literal["frames", "seconds"] = "frames",
    stamps: np.ndarray | None = None,
    all_pairs: bool = False,
) -> RPEResult:
    """Relative pose error of associated (N,4,4) poses for a delta in frames or seconds."""
    if delta_unit == "frames":
        if float(delta) != int(delta):
            raise ValueError("delta in frames must be an integer")
        pairs = pairs_by_frames(len(ref), int(delta), all_pairs)
    elif delta_unit == "seconds":
        if stamps is None:
            raise ValueError("delta in seconds needs the stamps")
        pairs = pairs_by_time(stamps, float(delta), all_pairs=all_pairs)
    else:
        raise ValueError(f"unknown delta unit {delta_unit!r} (frames, seconds)")
    if len(pairs) == 0:
        empty = np.zeros(0)
        return RPEResult(float(delta), delta_unit, 0, Stats.of(empty), Stats.of(empty))
    t_err, r_err = relative_errors(ref, est, pairs)
    return RPEResult(float(delta), delta_unit, len(pairs), Stats.of(t_err), Stats.of(r_err))


def end_drift(ref: np.ndarray, est: np.ndarray, stamps: np.ndarray | None = None) -> DriftResult:
    """Error of the estimated first->last relative pose (e.g. over one revolution)."""
    t_err, r_err = relative_errors(ref, est, np.array([[0, len(ref) - 1]]))
    gt_rel = se3.inv(ref[0]) @ ref[-1]
    path = float(np.sum(np.linalg.norm(np.diff(ref[:, :3, 3], axis=0), axis=1)))
    duration = float(stamps[-1] - stamps[0]) if stamps is not None and len(stamps) else 0.0
    return DriftResult(
        trans_m=float(t_err[0]),
        rot_deg=float(r_err[0]),
        gt_path_m=path,
        gt_rot_deg=float(np.degrees(se3.rotation_angle(gt_rel))),
        duration_s=duration,
    )


def tracking_loss(tracking_ok: np.ndarray) -> TrackingResult:
    """Count and share of frames a tracker flagged as lost."""
    ok = np.asarray(tracking_ok, dtype=bool)
    lost = int(np.count_nonzero(~ok))
    return TrackingResult(int(ok.size), lost, lost / ok.size if ok.size else float("nan"))


# --- reconstruction metrics ----------------------------------------------------------------------
def sample_surface(
    vertices: np.ndarray, triangles: np.ndarray, n: int, seed: int = 0
) -> np.ndarray:
    """n points uniformly distributed over a triangle mesh's area (deterministic for a seed).

    A mesh without triangles is treated as a point set: its vertices are returned.
    """
    V = np.asarray(vertices, dtype=float)
    F = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if F.size == 0:
        return V.copy()
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    rng = np.random.default_rng(seed)
    tri = rng.choice(len(F), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    return a[tri] + u[:, None] * (b - a)[tri] + v[:, None] * (c - a)[tri]


def surface_distances(
    points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray
) -> np.ndarray:
    """Unsigned distance [m] of each point to a triangle mesh's surface (Open3D raycasting)."""
    import open3d as o3d  # deferred: the trajectory metrics need no Open3D

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
        o3d.core.Tensor(np.ascontiguousarray(triangles, dtype=np.uint32).reshape(-1, 3)),
    )
    q = o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3))
    return scene.compute_distance(q).numpy().astype(float)


def reconstruction(
    est_vertices: np.ndarray,
    est_triangles: np.ndarray,
    gt_vertices: np.ndarray,
    gt_triangles: np.ndarray,
    tolerance_m: float = 0.005,
    samples: int = 20000,
    seed: int = 0,
) -> ReconstructionResult:
    """Accuracy and completeness of an estimated mesh against a ground-truth mesh.

    Accuracy: distances from points sampled on the estimated surface to the ground-truth
    surface (median, 95th percentile, mean). Completeness: share of points sampled on the
    ground-truth surface within `tolerance_m` of the estimated surface; precision is the same
    share the other way round, fscore their harmonic mean. Both meshes in the same frame.
    """
    est_tris = np.asarray(est_triangles).reshape(-1, 3)
    if len(est_vertices) == 0:
        nan = float("nan")
        return ReconstructionResult(nan, nan, nan, 0.0, 0.0, 0.0, tolerance_m, 0, 0)
    est_pts = sample_surface(est_vertices, est_tris, samples, seed)
    gt_pts = sample_surface(gt_vertices, gt_triangles, samples, seed + 1)
    d_acc = surface_distances(est_pts, gt_vertices, gt_triangles)
    if est_tris.size:
        d_comp = surface_distances(gt_pts, est_vertices, est_tris)
    else:  # a point set: nearest-point distance
        from scipy.spatial import cKDTree

        d_comp = cKDTree(np.asarray(est_vertices, dtype=float)).query(gt_pts)[0]
    completeness = float(np.mean(d_comp <= tolerance_m))
    precision = float(np.mean(d_acc <= tolerance_m))
    f = (
        2 * precision * completeness / (precision + completeness)
        if precision + completeness
        else 0.0
    )
    return ReconstructionResult(
        accuracy_median_m=float(np.median(d_acc)),
        accuracy_p95_m=float(np.percentile(d_acc, 95)),
        accuracy_mean_m=float(np.mean(d_acc)),
        completeness=completeness,
        precision=precision,
        fscore=float(f),
        tolerance_m=tolerance_m,
        est_samples=len(est_pts),
        gt_samples=len(gt_pts),
    )
