"""trajectory_writer: TUM lines on disk as each pose arrives, parseable by `tum.read_trajectory`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from rvdslam.nodes.lib import se3, tum
from rvdslam.nodes.lib.messages import Pose
from rvdslam.nodes.sinks.trajectory_writer import TrajectoryWriter
from rvdslam.runtime.node import NodeContext


def poses(n: int = 20, lost: tuple[int, ...] = (), gt: bool = True) -> list[Pose]:
    """A helix of poses (rotating about z), ground truth offset by 1 cm, read-only arrays."""
    out = []
    for i in range(n):
        T = se3.exp([0.01 * i, 0.002 * i, 0.0, 0.0, 0.0, 0.05 * i])
        G = se3.make(t=[0.01, 0, 0]) @ T
        for a in (T, G):
            a.flags.writeable = False
        out.append(
            Pose(
                seq=i, stamp=5.0 + i / 30, T=T, tracking_ok=i not in lost, gt_pose=G if gt else None
            )
        )
    return out


def writer(tmp_path: Path, **params) -> TrajectoryWriter:
    return TrajectoryWriter(context=NodeContext(name="traj", out_dir=tmp_path), **params)


def test_lines_are_on_disk_as_poses_arrive(tmp_path: Path) -> None:
    w = writer(tmp_path)
    sent = poses(10)
    for k, p in enumerate(sent, start=1):
        assert w.process("poses", p) is None
        # Flushed: another reader sees every line so far, before finish or close.
        stamps, T = tum.read_trajectory(tmp_path / "trajectory.txt")
        assert len(stamps) == k
    np.testing.assert_allclose(stamps, [p.stamp for p in sent], atol=1e-6)
    np.testing.assert_allclose(T, [p.T for p in sent], atol=1e-8)
    assert not (tmp_path / "groundtruth.txt").exists()  # gt_path "" by default
    w.finish()
    w.close()
    assert w.summary()["poses_written"] == 10
    assert (tmp_path / "trajectory.txt").read_text().startswith("# trajectory")


def test_lost_poses_included_by_default_or_skipped(tmp_path: Path) -> None:
    sent = poses(10, lost=(3, 4))
    for include, expected in [(True, 10), (False, 8)]:
        w = writer(tmp_path, path=f"t_{include}.txt", include_lost=include)
        for p in sent:
            w.process("poses", p)
        w.close()
        stamps, _ = tum.read_trajectory(tmp_path / f"t_{include}.txt")
        assert len(stamps) == expected
        assert (sent[3].stamp in np.round(stamps, 6)) == include
    assert w.summary()["lost_skipped"] == 2


def test_ground_truth_file(tmp_path: Path) -> None:
    w = writer(tmp_path, gt_path="gt/groundtruth.txt")
    sent = poses(12)
    sent[5] = sent[5].replace(gt_pose=None)  # a pose without ground truth: skipped there
    for p in sent:
        w.process("poses", p)
    w.close()
    stamps, G = tum.read_trajectory(tmp_path / "gt" / "groundtruth.txt")
    assert len(stamps) == 11 and w.summary()["gt_poses_written"] == 11
    with_gt = [p for p in sent if p.gt_pose is not None]
    np.testing.assert_allclose(G, [p.gt_pose for p in with_gt], atol=1e-8)
    assert len(tum.read_trajectory(tmp_path / "trajectory.txt")[0]) == 12


def test_absolute_path_and_reset(tmp_path: Path) -> None:
    target = tmp_path / "elsewhere" / "traj.txt"
    w = TrajectoryWriter(context=NodeContext(out_dir=tmp_path / "run"), path=str(target))
    sent = poses(6)
    for p in sent[:3]:
        w.process("poses", p)
    w.reset()  # keeps the file, marks the restart with a comment
    for p in sent[3:]:
        w.process("poses", p)
    w.close()
    assert "# reset\n" in target.read_text()
    assert len(tum.read_trajectory(target)[0]) == 6


def test_params_are_validated() -> None:
    with pytest.raises(ValidationError):
        TrajectoryWriter(path="")
    with pytest.raises(ValidationError):
        TrajectoryWriter(inclde_lost=False)
