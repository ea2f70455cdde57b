"""A constant-spin motion model of the target, fitted online from a tracker's accepted motions.

A target spinning at a constant rate about a fixed axis, seen from a camera that holds its
station, moves the camera (in the target's frame, which is the tracker's map) by the same
twist in every second: the per-second twist of the last `window` accepted motions, averaged,
is the prediction (a per-component median: robust to a wrong estimate), and its rotation part is the spin the rendezvous operator needs (axis and
rate). Torque-free tumbling (nutation) changes the twist slowly; the window follows it.
The reported spin averages every accepted motion of the run in the map frame (on the shipped
arc, kiss_icp's 5-frame window gave 8.8 deg/s against a true 8.0).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from rvdslam.nodes.lib import se3


class ConstantSpin:
    """Per-second camera twists (x y z rx ry rz, camera frame) of the last `window` motions."""

    def __init__(self, window: int) -> None:
        self.window = window
        self.reset()

    def reset(self) -> None:
        self._twists: deque[np.ndarray] = deque(maxlen=self.window)
        self._stamp: float | None = None  # stamp of the last accepted frame
        self._T_map_last = np.eye(4)
        self._map_sum = np.zeros(6)  # sum of twist * dt in the map frame (v, w)
        self._seconds = 0.0

    @property
    def ready(self) -> bool:
        return bool(self._twists)

    def rate(self) -> np.ndarray:
        """The twist per second, median per component of the window (zero before any
        motion). A median: one wrong estimate that passed the tracker's checks (the upper
        stage's first frame after a lost span, 2 deg off in one frame) moved a 5-frame mean
        by 0.4 deg per frame and the pose coasted on it through the next lost frames."""
        return np.median(self._twists, axis=0) if self._twists else np.zeros(6)

    def seconds_to(self, stamp: float) -> float:
        """Seconds from the model's last frame to `stamp` (1 for streams without time
        stamps, or a stamp not after it)."""
        if self._stamp is None or not stamp > self._stamp:
            return 1.0
        return stamp - self._stamp

    def predict(self, stamp: float) -> np.ndarray:
        """T_last_curr: the motion expected from the last accepted frame to `stamp`."""
        return se3.exp(self.rate() * self.seconds_to(stamp))

    def update(self, T_last_curr: np.ndarray, stamp: float, T_map_curr: np.ndarray) -> None:
        """Learn from an accepted motion (the first frame only sets the clock)."""
        if self._stamp is not None:
            dt = self.seconds_to(stamp)
            xi = se3.log(T_last_curr)
            self._twists.append(xi / dt)
            R, t = self._T_map_last[:3, :3], self._T_map_last[:3, 3]
            w = R @ xi[3:]  # the twist in the map frame (adjoint of the last pose)
            self._map_sum += np.concatenate([R @ xi[:3] + np.cross(t, w), w])
            self._seconds += dt
        self._stamp, self._T_map_last = stamp, np.array(T_map_curr, dtype=float)

    def coast(self, stamp: float, T_map_curr: np.ndarray) -> None:
        """Move the clock and the last pose to a frame whose motion the model itself gave
        (tracking lost, or a degenerate view) without learning from it: a prediction fed
        back as a measurement would only echo the model."""
        self._stamp, self._T_map_last = stamp, np.array(T_map_curr, dtype=float)

    def summary(self) -> dict[str, float | list[float]]:
        """The target's spin over the run, in the map frame: mean rate [deg/s], unit axis
        (the target's angular velocity, opposite to the camera's apparent turn) and the axis
        point nearest the map origin [m]."""
        if self._seconds <= 0:
            return {"spin_rate_deg_s": 0.0}
        xi = self._map_sum / self._seconds
        v, w = xi[:3], xi[3:]
        speed = float(np.linalg.norm(w))
        if speed < 1e-12:
            return {"spin_rate_deg_s": 0.0}
        axis = -w / speed
        point = np.cross(w, v) / speed**2  # on the screw axis, nearest the origin
        return {
            "spin_rate_deg_s": float(np.degrees(speed)),
            "spin_axis_map": [float(a) for a in axis],
            "spin_axis_point_map_m": [float(a) for a in point],
        }
