"""How the target turns: a constant spin about a fixed axis, or torque-free tumbling.

Both give `rotation(t)`, the body's attitude R_inertial_body at time `t` [s] (identity at
t = 0 but for a spin's start angle), about the body origin: the centre of mass, which stays.

`Spin` is the thesis's turntable: a constant rate about body z. `Tumble` is what a dead
satellite does: torque-free rigid-body motion, Euler's equations
``I dw/dt = (I w) x w`` for the body angular velocity `w` with an asymmetric principal inertia
`I`, and the attitude quaternion ``dq/dt = q (x) (0, w) / 2``. Angular momentum is fixed in
inertial space and kinetic energy is constant, while `w` moves in the body (polhode) and in
space (herpolhode): spin plus nutation, the rotation axis not fixed. Integrated once over the
whole run with scipy's DOP853 at rtol = atol = 1e-12 (tests/test_scenario_motion.py: momentum
and energy conserved to about 1e-10 over a revolution), read out of its dense output.
"""

from __future__ import annotations

import numpy as np

from rvdslam.nodes.lib.se3 import rotation_from_quat, rotation_from_rotvec


def check_body(
    inertia: tuple[float, ...] | np.ndarray, axis: tuple[float, ...] | np.ndarray
) -> None:
    """Raise ValueError unless `inertia` are three positive principal moments of a real body
    (I1 + I2 >= I3) and `axis` a non-zero 3-vector."""
    moments = np.asarray(inertia, dtype=float)
    if moments.shape != (3,) or not (moments > 0).all():
        raise ValueError(f"inertia must be three positive moments, got {list(inertia)}")
    a, b, c = np.sort(moments)
    if c > a + b + 1e-12 * c:
        raise ValueError(f"inertia {list(inertia)} breaks I1 + I2 >= I3: no rigid body has it")
    w = np.asarray(axis, dtype=float)
    if w.shape != (3,) or not np.linalg.norm(w) > 0:
        raise ValueError(f"tumble axis must be a non-zero 3-vector, got {list(axis)}")


class Spin:
    """Constant rate `rate_dps` about body z, starting at angle `start_deg`."""

    def __init__(self, rate_dps: float, start_deg: float = 0.0) -> None:
        self.rate_dps, self.start_deg = rate_dps, start_deg

    def rotation(self, t: float) -> np.ndarray:
        """R_inertial_body at `t`: about z by the spin angle (at t = 0 by `start_deg`)."""
        angle = np.deg2rad(self.start_deg + self.rate_dps * t)
        return rotation_from_rotvec([0.0, 0.0, angle])


class Tumble:
    """Torque-free rigid body: principal moments `inertia` (any scale), initial body angular
    velocity along `axis` (body frame) at `rate_dps`, integrated over [0, `duration_s`]."""

    def __init__(
        self,
        inertia: tuple[float, float, float] | np.ndarray,
        axis: tuple[float, float, float] | np.ndarray,
        rate_dps: float,
        duration_s: float,
    ) -> None:
        from scipy.integrate import solve_ivp  # here: a graph's validation imports no scipy

        check_body(inertia, axis)
        self.inertia = np.asarray(inertia, dtype=float)
        axis = np.asarray(axis, dtype=float)
        self.w0 = np.deg2rad(rate_dps) * axis / np.linalg.norm(axis)
        self.duration = float(duration_s)
        y0 = np.concatenate([[0.0, 0.0, 0.0, 1.0], self.w0])  # quaternion x y z w, then w
        sol = solve_ivp(
            self._rhs, (0.0, max(self.duration, 1e-9)), y0, method="DOP853",
            rtol=1e-12, atol=1e-12, dense_output=True,
        )  # fmt: skip
        if not sol.success:
            raise RuntimeError(f"tumble integration failed: {sol.message}")
        self._sol = sol.sol

    def _rhs(self, _t: float, y: np.ndarray) -> np.ndarray:
        q, w = y[:4], y[4:]
        v, s = q[:3], q[3]
        dq = 0.5 * np.concatenate([s * w + np.cross(v, w), [-v @ w]])
        dw = np.cross(self.inertia * w, w) / self.inertia
        return np.concatenate([dq, dw])

    def _state(self, t: float) -> np.ndarray:
        if not -1e-9 <= t <= self.duration + 1e-9:
            raise ValueError(f"t = {t} s outside the integrated span [0, {self.duration}] s")
        return self._sol(min(max(t, 0.0), self.duration))

    def rotation(self, t: float) -> np.ndarray:
        """R_inertial_body at `t`."""
        q = self._state(t)[:4]
        return rotation_from_quat(q / np.linalg.norm(q))

    def omega_body(self, t: float) -> np.ndarray:
        """Angular velocity in the body frame at `t` [rad/s]."""
        return self._state(t)[4:]

    def momentum(self, t: float) -> np.ndarray:
        """Angular momentum in the inertial frame at `t` (constant for a torque-free body)."""
        return self.rotation(t) @ (self.inertia * self.omega_body(t))

    def energy(self, t: float) -> float:
        """Rotational kinetic energy at `t` (constant)."""
        w = self.omega_body(t)
        return 0.5 * float(w @ (self.inertia * w))
