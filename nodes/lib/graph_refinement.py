"""Global refinement of a closed pose graph at the end of the stream (multiway registration).

During the stream a key frame is aligned only to its few predecessors and, once a revolution
later, to a loop partner; each of those edges has its own error (0.25 deg on average on the
debris and cubesat targets after the model tracker, up to 1.7 deg), and the poses between the
loops are a chain of them. Once the loop is closed, the optimised poses are a consistent
guess everywhere, so every key frame can be aligned to every key frame whose view overlaps
it (viewing directions within `angle_deg`: neighbours, a few steps apart, and across the
seam), and the graph optimised again with all of them, as Open3D's multiway registration
does; repeated while the graph still moves. `refine` takes the pose graph's own checked
alignment (its gate and its degeneracy-aware information) and optimiser, so the edges it
adds are judged like the stream's.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from rvdslam.nodes.lib import se3

if TYPE_CHECKING:
    import open3d as o3d

# (source, target, guess T_target_source) -> (T_target_source, 6x6 information), None: refused
Align = Callable[[int, int, np.ndarray], "tuple[np.ndarray, np.ndarray] | None"]


@dataclass
class Refinement:
    """What a refinement did: pairs checked and accepted per round, the largest rotation of a
    key frame per round [deg], its cost (CPU of the calling thread and wall) [s], and what the
    caller's post-check found (the pose graph's `_checked`: kept or rolled back)."""

    pairs: list[int] = field(default_factory=list)
    accepted: list[int] = field(default_factory=list)
    moved_deg: list[float] = field(default_factory=list)
    cpu_s: float = 0.0
    wall_s: float = 0.0
    check: dict[str, Any] = field(default_factory=dict)  # the caller's post-check

    def summary(self) -> dict[str, Any]:
        return {
            **self.check,
            "rounds": len(self.pairs),
            "pairs": self.pairs,
            "accepted": self.accepted,
            "moved_deg": [round(m, 4) for m in self.moved_deg],
            "cpu_s": round(self.cpu_s, 3),
            "wall_s": round(self.wall_s, 3),
        }


def view_pairs(
    poses: list[np.ndarray], angle_deg: float, max_pairs: int, min_gap: int = 2
) -> list[tuple[int, int]]:
    """(source, target) key-frame pairs, source > target + `min_gap` - 1, whose viewing
    directions (camera z in the map frame) are within `angle_deg`, at most `max_pairs` of
    them (the closest directions); consecutive key frames (min_gap 2) are left out, their
    odometry edge joins them already."""
    if len(poses) < 2:
        return []
    z = np.array([T[:3, 2] for T in poses])
    cos = z @ z.T
    close = np.triu(cos >= np.cos(np.radians(angle_deg)), k=min_gap)
    target, source = np.nonzero(close)
    keep = np.sort(np.argsort(-cos[target, source], kind="stable")[:max_pairs])
    return [(int(source[k]), int(target[k])) for k in keep]


def _poses(graph: o3d.pipelines.registration.PoseGraph) -> list[np.ndarray]:
    return [np.array(n.pose) for n in graph.nodes]


def refine(
    graph: o3d.pipelines.registration.PoseGraph,
    align: Align,
    optimise: Callable[[], None],
    angle_deg: float,
    pairs_per_keyframe: float,
    rounds: int,
    min_move_deg: float,
) -> Refinement:
    """Up to `rounds` times: align every overlapping pair (`view_pairs`, at most
    `pairs_per_keyframe` times the key frames) from the graph's
    current poses with `align`, put the accepted ones in `graph` as uncertain edges (the
    optimiser's line process may prune them) in place of the last round's, and `optimise`;
    stop once no key frame turned more than `min_move_deg`. Changes `graph` in place."""
    from open3d.pipelines import registration

    done = Refinement()
    t0, c0 = time.perf_counter(), time.thread_time()
    # copies: the graph's edge list hands out references into its own storage, which the
    # `clear` below lets the next appends overwrite
    base = [registration.PoseGraphEdge(e) for e in graph.edges]
    for _ in range(rounds):
        before = _poses(graph)
        pairs = view_pairs(before, angle_deg, int(pairs_per_keyframe * len(before)))
        added = []
        for s, t in pairs:
            answer = align(s, t, se3.inv(before[t]) @ before[s])
            if answer is not None:
                T, info = answer
                added.append(registration.PoseGraphEdge(s, t, T, info, uncertain=True))
        graph.edges.clear()
        for e in base + added:
            graph.edges.append(e)
        optimise()
        after = _poses(graph)
        moved = max(float(np.degrees(se3.rotation_angle(se3.inv(a) @ b)))
                    for a, b in zip(before, after, strict=True))  # fmt: skip
        done.pairs.append(len(pairs))
        done.accepted.append(len(added))
        done.moved_deg.append(moved)
        if moved < min_move_deg:
            break
    done.cpu_s, done.wall_s = time.thread_time() - c0, time.perf_counter() - t0
    return done


def between_key_frames(
    stamps: np.ndarray, key_stamps: np.ndarray, key_poses: list[np.ndarray]
) -> list[np.ndarray | None]:
    """The pose at each of `stamps` on the geodesic between the refined key frames around it,
    by time (None before the first key frame or after the last: keep what is there).

    Replaces the tracker's pose relative to its key frame: after the model tracker its
    rotation error there is 0.3 deg on average (0.24 deg a step, noise that does not add up),
    while the target's motion over the 5 deg between key frames is smooth (constant spin is
    exactly a geodesic). Measured on the refined graphs: ATE 7.5 -> 2.8 mm on debris, 9.2 ->
    6.2 on cubesat; keeping a quarter of the tracker's departure from its own geodesic gave
    3.2 / 6.3 mm, all of it 7.5 / 9.2.
    """
    key_stamps = np.asarray(key_stamps, dtype=float)
    out: list[np.ndarray | None] = []
    for t in np.asarray(stamps, dtype=float):
        k = int(np.searchsorted(key_stamps, t, side="right")) - 1
        if k < 0 or k >= len(key_stamps) - 1:
            exact = len(key_stamps) and k >= 0 and t == key_stamps[-1]
            out.append(key_poses[-1] if exact else None)
            continue
        a = (t - key_stamps[k]) / (key_stamps[k + 1] - key_stamps[k])
        A, B = key_poses[k], key_poses[k + 1]
        out.append(A @ se3.exp(a * se3.log(se3.inv(A) @ B)))
    return out
