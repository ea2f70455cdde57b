"""True tumbling: torque-free rigid-body motion conserves momentum and energy, and nutates."""

from __future__ import annotations

import numpy as np
import pytest

from rvdslam.nodes.drivers.scenario import Scenario
from rvdslam.nodes.lib import camera, se3
from rvdslam.nodes.scene.motion import Spin, Tumble

INERTIA = (0.5, 0.8, 1.0)  # asymmetric: three different moments


def test_momentum_in_space_and_energy_are_conserved() -> None:
    m = Tumble(INERTIA, (0.25, 0.15, 1.0), 5.0, 72.0)  # one nominal revolution
    L0, E0 = m.momentum(0.0), m.energy(0.0)
    for t in np.linspace(0.0, 72.0, 37):
        np.testing.assert_allclose(m.momentum(t), L0, rtol=0, atol=1e-10 * np.linalg.norm(L0))
        assert m.energy(t) == pytest.approx(E0, rel=1e-10)
        R = m.rotation(t)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


def test_nutation_moves_the_body_axis_and_the_rotation_axis() -> None:
    m = Tumble(INERTIA, (0.25, 0.15, 1.0), 5.0, 72.0)
    ts = np.linspace(0.0, 72.0, 145)
    L = m.momentum(0.0) / np.linalg.norm(m.momentum(0.0))
    # the body z axis cones about the fixed momentum, at a varying angle (nutation)
    cone = [np.rad2deg(np.arccos(m.rotation(t)[:, 2] @ L)) for t in ts]
    assert max(cone) - min(cone) > 3.0
    # the rotation axis is not fixed in space: w in the inertial frame wanders by degrees
    w = np.array([m.rotation(t) @ m.omega_body(t) for t in ts])
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    assert np.rad2deg(np.arccos(np.clip(w @ w[0], -1, 1))).max() > 10.0
    # while a spin keeps its axis exactly
    s = Spin(5.0)
    np.testing.assert_allclose(s.rotation(33.0)[:, 2], [0.0, 0.0, 1.0], atol=1e-15)


def test_symmetric_top_matches_the_analytic_solution() -> None:
    """I1 = I2: the body-frame w precesses about z at (I3 - I1) / I1 * w3 (Landau-Lifshitz)."""
    inertia = (0.6, 0.6, 1.0)
    m = Tumble(inertia, (0.3, 0.0, 1.0), 20.0, 30.0)
    w0 = m.omega_body(0.0)
    rate = (inertia[2] - inertia[0]) / inertia[0] * w0[2]
    for t in (0.0, 7.3, 30.0):
        c, s = np.cos(rate * t), np.sin(rate * t)
        expected = [w0[0] * c - w0[1] * s, w0[0] * s + w0[1] * c, w0[2]]
        np.testing.assert_allclose(m.omega_body(t), expected, atol=1e-11)


@pytest.mark.parametrize(
    ("inertia", "axis", "message"),
    [((1, 1, 3), (0, 0, 1), r"I1 \+ I2"), ((1, -1, 1), (0, 0, 1), "positive"),
     ((1, 1, 1), (0, 0, 0), "non-zero")],
)  # fmt: skip
def test_impossible_bodies_are_refused(inertia, axis, message) -> None:
    with pytest.raises(ValueError, match=message):
        Tumble(inertia, axis, 5.0, 1.0)


def test_tumbling_scenario_ground_truth() -> None:
    s = Scenario(motion="tumble", target="box_wing", spin_rate_dps=6.0, frames=90, noise=False)
    np.testing.assert_allclose(s.gt_pose(0), np.eye(4), atol=1e-12)
    centre = s.T_map_body[:3, 3]
    for i in (0, 30, 89):  # the centre of mass stays where it is in the camera frame, 2 m ahead
        seen = camera.transform(se3.inv(s.gt_pose(i)), centre[None])
        np.testing.assert_allclose(seen, [[0.0, 0.0, 2.0]], atol=1e-9)
    # frame-to-frame rotation near 6 deg/s / 15 Hz = 0.4 deg (|w| varies while tumbling)
    step = np.rad2deg(se3.rotation_angle(se3.inv(s.gt_pose(44)) @ s.gt_pose(45)))
    assert 0.2 < step < 0.6
    assert s.summary()["motion"] == "tumble" and s.params.inertia is None
