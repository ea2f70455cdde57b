"""Speed of rvdslam.nodes.lib.metrics against evo on the same trajectory (ATE + RPE per frame).

Prints one line per figure: `name value unit [ratio vs peer]`.
    .venv/bin/python bench/metrics.py [--poses 5000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import copy
import time

import numpy as np
from evo.core import metrics as evo_metrics
from evo.core import sync as evo_sync
from evo.core.trajectory import PoseTrajectory3D

from rvdslam.nodes.lib import metrics, se3


def trajectories(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    t = np.arange(n) / 30.0
    ref = np.array(
        [
            se3.exp(np.r_[np.cos(a), 0.1 * np.sin(3 * a), np.sin(a), 0, a, 0])
            for a in np.linspace(0, 2 * np.pi, n)
        ]
    )
    est = np.array(
        [se3.exp(np.r_[rng.normal(0, 0.005, 3), rng.normal(0, 0.005, 3)]) @ T for T in ref]
    )
    return t, ref, t + rng.uniform(-0.003, 0.003, n), est


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        s = time.perf_counter()
        fn()
        times.append(time.perf_counter() - s)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=5000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    t_ref, ref, t_est, est = trajectories(args.poses)

    def ours() -> float:
        i, j = metrics.match_stamps(t_ref, t_est, 0.01)
        a = metrics.ate(ref[i], est[j])
        metrics.rpe(ref[i], est[j], 1, "frames")
        return a.trans_m.rmse

    def evo() -> float:
        r, e = evo_sync.associate_trajectories(
            PoseTrajectory3D(poses_se3=list(ref), timestamps=t_ref),
            PoseTrajectory3D(poses_se3=list(est), timestamps=t_est),
            max_diff=0.01,
        )
        e = copy.deepcopy(e)
        e.align(r)
        ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
        ape.process_data((r, e))
        for rel in (
            evo_metrics.PoseRelation.translation_part,
            evo_metrics.PoseRelation.rotation_angle_deg,
        ):
            evo_metrics.RPE(rel, 1, evo_metrics.Unit.frames).process_data((r, e))
        return ape.get_statistic(evo_metrics.StatisticsType.rmse)

    assert abs(ours() - evo()) < 1e-6
    t_ours, t_evo = best(ours, args.repeat), best(evo, args.repeat)
    print(f"metrics_ate_rpe_ms {1000 * t_ours:.1f} ms {t_evo / t_ours:.1f}x faster than evo")
    print(f"evo_ate_rpe_ms {1000 * t_evo:.1f} ms")
    print(f"metrics_poses {args.poses} poses")


if __name__ == "__main__":
    main()
