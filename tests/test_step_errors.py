"""`nodes/lib/step_errors.py`: whether a tracker's step errors cancel or add up, from ICP's
corrections of its steps along each alignment's weakest direction."""

from __future__ import annotations

import numpy as np

from rvdslam.nodes.lib import degeneracy
from rvdslam.nodes.lib.step_errors import StepCorrections

# roll (rz) the weakest direction, as the stage's end-on view
INFO = np.diag([1.0, 1.0, 1.0, 1.0, 1.0, 1e-3])
WEAK = degeneracy.analyse(INFO, np.zeros(3), 1.0, 0.02)  # rz unconstrained


def corrections(errors: np.ndarray, flip_every: int = 0) -> StepCorrections:
    """The step errors `errors` [rad of roll] as ICP's corrections, the analysis's weakest
    eigenvector negated every `flip_every` steps (eigen-solvers pick either sign)."""
    out = StepCorrections()
    weak = WEAK
    flipped = degeneracy.Constraint(
        weak.values, -weak.vectors, weak.constrained, weak.pivot, weak.lever_m
    )
    for i, e in enumerate(errors):
        w = flipped if flip_every and (i // flip_every) % 2 else weak
        out.add(w, np.array([0.0, 0.0, 0.0, 0.0, 0.0, e]))
    return out


def test_errors_that_cancel_read_below_one_and_errors_that_add_up_do_not() -> None:
    """A frame-to-model tracker's step errors are differences of bounded errors (cancel); a
    frame-to-frame tracker's are independent (add up) or biased (drift). One seeded draw of
    70 steps, about a revolution's key frames: the ratio of independent errors scatters by
    about 0.35 about 1 at that length, so this is a draw that reads them right, not a bound."""
    rng = np.random.default_rng(0)
    bounded = rng.normal(0.0, 0.01, 71)  # the tracker's error at each key frame
    cancelling = corrections(np.diff(bounded), flip_every=5)
    adding = corrections(rng.normal(0.0, 0.01, 70), flip_every=5)
    drifting = corrections(rng.normal(0.01, 0.01, 70), flip_every=5)
    assert cancelling.values[5] * np.diff(bounded)[5] > 0  # the flipped axis is followed
    r_cancel, r_add, r_drift = (c.variance_ratio(8) for c in (cancelling, adding, drifting))
    print("variance ratios at 8 steps", r_cancel, r_add, r_drift)
    assert r_cancel is not None and r_add is not None and r_drift is not None
    assert r_cancel < 0.5 and 0.85 < r_add < 2.0 < r_drift


def test_too_few_corrections_or_weak_steps_say_nothing() -> None:
    """Fewer than two horizons of weak steps, or weak steps under `MIN_WEAK_SHARE` of the
    checked ones (the weakest direction then changes from view to view), give no ratio."""
    strong = degeneracy.analyse(INFO, np.zeros(3), 1.0, 1e-4)  # every direction constrained
    mixed = corrections(np.diff(np.random.default_rng(1).normal(0.0, 0.01, 41)))
    assert mixed.variance_ratio(8) is not None
    for _ in range(14):  # 40 weak of 54: under three quarters
        mixed.add(strong, np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.01]))
    assert mixed.steps == 54 and len(mixed.values) == 40
    assert mixed.variance_ratio(8) is None
    assert corrections(np.full(15, 0.01)).variance_ratio(8) is None
    assert corrections(np.zeros(40)).variance_ratio(8) is None
    steady = corrections(np.full(16, 0.01)).variance_ratio(8)  # a pure drift: 8 steps add up
    assert steady is not None and abs(steady - 8.0) < 1e-9
