"""Whether a tracker's key-frame step errors cancel or add up, read from ICP's corrections of
its steps (no ground truth).

A frame-to-model tracker is measured against its fused model: its error at key frame i stays
bounded, so an error in one step is taken back by the next ones; a frame-to-frame tracker's
step errors add up. ICP's correction of a step (the key-frame clouds' answer against the
tracker's relative pose), along the alignment's weakest direction, is the tracker's step
error there plus ICP's own noise. Summed over `horizon` consecutive steps, its mean square is
`horizon` times a single step's when the errors add up (variance ratio 1; more under a
drift), and less when they cancel. Only steps whose weakest direction is weak count, and only
when they are most of the steps (`MIN_WEAK_SHARE`): then the series follows one direction of
the body (the stage's roll, the sphere's rotation), not whichever is weakest in a passing view.
Measured on one revolution at 10 deg/s, at 12 steps, weak below 0.02 (per step edge, replays of
the study's tracker output): the model tracker on the nutating upper stage 0.69 (58 of 70 steps
weak), on the spinning one 0.76 (all weak), on the sphere 0.21; KISS-ICP on the nutating stage
4.25, DIFODO and RGB-D odometry on the sphere 3.69 and 0.84. On cubesat half the steps are weak
(model tracker 34 of 68, KISS-ICP 37 of 73), and there the tracker's motion in them made a
chain without loops worse (23.6 -> 40.4 mm, 29.8 -> 39.7), though they read 0.31 and 0.09.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rvdslam.nodes.lib import degeneracy

# At least this share of the checked steps weak for the ratio to say anything (see above)
MIN_WEAK_SHARE = 0.75


@dataclass
class StepCorrections:
    """ICP's corrections of a tracker's weak steps along each alignment's weakest direction
    [m of surface motion], the direction's sign kept continuous from step to step, and the
    number of checked steps."""

    values: list[float] = field(default_factory=list)
    steps: int = 0
    _axis: np.ndarray | None = None

    def add(self, weak: degeneracy.Constraint, delta: np.ndarray) -> None:
        """One checked step's correction `delta` (x y z rx ry rz about the camera of the
        alignment's target), kept along `weak`'s weakest eigen-direction if that direction is
        unconstrained."""
        self.steps += 1
        if weak.constrained[0]:
            return
        axis = weak.vectors[:, 0]
        if self._axis is not None and float(axis @ self._axis) < 0:
            axis = -axis
        self._axis = axis
        self.values.append(float(axis @ weak.coordinates(delta)))

    def variance_ratio(self, horizon: int) -> float | None:
        """Mean square of the sums of `horizon` consecutive corrections over `horizon` times
        a single one's; None below 2 `horizon` corrections, below `MIN_WEAK_SHARE` of the
        steps, or with none non-zero."""
        c = np.asarray(self.values, dtype=float)
        single = float(np.mean(c**2)) if len(c) else 0.0
        if len(c) < max(2 * horizon, MIN_WEAK_SHARE * self.steps) or single == 0.0:
            return None
        sums = np.convolve(c, np.ones(horizon), mode="valid")
        return float(np.mean(sums**2)) / (horizon * single)
