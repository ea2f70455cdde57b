"""The thesis's reference scenario, rendered: a target turning in front of a Kinect v2.

The target is one of the library's bodies (`target`: the GEO mock-up by default, or an upper
stage, a cubesat, a box-wing satellite, a debris fragment, a sphere; `rvdslam scenario --list`).
Its body z axis is tilted towards the sensor by `axis_tilt_deg` and rolled about the line of
sight by `axis_roll_deg` (the thesis: "tilted diagonally towards the sensor"). `motion: spin`
turns it uniformly about that axis at `spin_rate_dps` (the thesis's turntable); `motion:
tumble` lets it tumble torque-free from an initial angular velocity of `spin_rate_dps` along
`tumble_axis` (body frame) with principal moments `inertia` (the target's own by default):
spin plus nutation, the rotation axis moving in space. The camera holds still `distance_m`
from the centre of mass, looking at it, in front of the static lab (stand, cloth-covered
wall, floor); `sun_direction` moves the lighting preset's light.

Ground truth: `gt_pose` is `T_map_camera` with the **map = the target's body frame as first
seen**, placed so that it coincides with the camera frame at frame 0. Frame 0's gt is
therefore exactly the identity, as for a tracker that starts at identity, and the camera's
apparent motion is the inverse of the target's spin. `target.ply` written beside a recording
is the mock-up in that map frame (the target as the camera sees it at frame 0), so a mapper's
mesh can be compared with it directly.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from rvdslam.nodes.lib import se3
from rvdslam.nodes.lib.messages import RGBDFrame, StereoPair
from rvdslam.nodes.scene.motion import Spin, Tumble, check_body
from rvdslam.nodes.scene.targets import TARGET_NAMES, target
from rvdslam.runtime.node import Emitted, Params, Source

if TYPE_CHECKING:
    import open3d as o3d

    from rvdslam.nodes.scene.mesh import SceneMesh
    from rvdslam.nodes.scene.render import Renderer


class Scenario(Source):
    """Synthetic RACOON scenario: a spinning or tumbling target seen by a Kinect v2, with gt."""

    outputs: ClassVar = {"frames": RGBDFrame, "stereo": StereoPair}
    rate_hz: float = 15.0

    class Params(Params):
        target: Literal[TARGET_NAMES] = Field(
            "geo", description="library body (rvdslam scenario --list)"
        )
        motion: Literal["spin", "tumble"] = Field(
            "spin", description="spin: constant about body z | tumble: torque-free, nutating"
        )
        spin_rate_dps: float = Field(
            2.0, ge=-180, le=180, description="spin rate about z (tumble: initial |w|) [deg/s]"
        )
        tumble_axis: tuple[float, float, float] = Field(
            (0.25, 0.15, 1.0), description="tumble: initial angular velocity direction, body"
        )
        inertia: tuple[float, float, float] | None = Field(
            None, description="tumble: principal moments x y z, relative (None: the target's)"
        )
        distance_m: float = Field(2.0, ge=0.8, le=3.5, description="camera to spin centre [m]")
        axis_tilt_deg: float = Field(
            35.0, ge=-90, le=90, description="spin axis tilted towards the sensor [deg]"
        )
        axis_roll_deg: float = Field(
            20.0, ge=-180, le=180, description="tilted axis rolled about the line of sight [deg]"
        )
        start_deg: float = Field(0.0, description="spin angle at frame 0 [deg]")
        lighting: Literal["lab", "sun_behind", "sun_left", "earth_albedo"] = Field(
            "lab", description="lighting preset"
        )
        sun_direction: tuple[float, float, float] | None = Field(
            None, description="towards the light, camera frame (None: the preset's)"
        )
        duration_deg: float = Field(
            360.0, gt=0, le=3600, description="length of the run as spin angle [deg]"
        )
        frames: int | None = Field(
            None, ge=1, le=1_000_000, description="number of frames (overrides duration_deg)"
        )
        rate_hz: float = Field(15.0, gt=0, le=120, description="frame rate [Hz]")
        width: int = Field(512, ge=16, le=4096, description="image width [px]")
        height: int = Field(424, ge=16, le=4096, description="image height [px]")
        fx: float = Field(366.2, gt=0, description="focal length x [px]")
        fy: float = Field(366.2, gt=0, description="focal length y [px]")
        cx: float = Field(259.7, description="principal point x [px]")
        cy: float = Field(202.2, description="principal point y [px]")
        depth_scale: float = Field(1000.0, gt=0, le=10000, description="depth units per metre")
        noise: bool = Field(True, description="Kinect v2-like depth and colour noise")
        ir: bool = Field(False, description="also render the active-IR image (RGBDFrame.ir)")
        stereo_baseline_m: float | None = Field(
            None,
            gt=0,
            le=1,
            description="also a stereo pair on `stereo`, right camera this far "
            "to the right (a ZED: 0.12) [m]",
        )
        background: bool = Field(True, description="render the lab (stand, wall, floor)")
        seed: int = Field(0, ge=0, description="random seed (noise, MLI crinkles, debris)")
        target_path: str = Field(
            "", description="also write the target mesh (map frame) here, for evaluation ('': no)"
        )

        @model_validator(mode="after")
        def _a_real_body(self) -> Scenario.Params:
            check_body(self.inertia or (1.0, 1.0, 1.0), self.tumble_axis)
            return self

    def setup(self) -> None:
        from rvdslam.nodes.scene.lab import lab_background  # Open3D and numba: here, not on load

        p = self.params
        self.rate_hz = p.rate_hz
        if p.frames is not None:
            self.n_frames = p.frames
        elif p.spin_rate_dps == 0:
            raise ValueError("spin_rate_dps is 0: give `frames` instead of duration_deg")
        else:
            self.n_frames = max(1, round(p.duration_deg / abs(p.spin_rate_dps) * p.rate_hz))
        self.spec = target(p.target)
        self.target = self.spec.build(p.seed)
        self.background = lab_background(p.distance_m) if p.background else None
        self.renderer = self._renderer(self.background, p.seed, ir=p.ir)
        self.right = self._right_renderer() if p.stereo_baseline_m else None
        if p.motion == "tumble":
            inertia = p.inertia or self.spec.inertia
            span = (self.n_frames - 1) / p.rate_hz
            self.motion: Spin | Tumble = Tumble(inertia, p.tumble_axis, p.spin_rate_dps, span)
        else:
            self.motion = Spin(p.spin_rate_dps, p.start_deg)
        # spin axis: body z up (camera -y), tilted towards the camera, rolled about the view
        body_up = np.stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]], axis=1)
        tilt = se3.rotation_from_rotvec([np.deg2rad(p.axis_tilt_deg), 0, 0])
        roll = se3.rotation_from_rotvec([0, 0, np.deg2rad(p.axis_roll_deg)])
        self._base = se3.make(roll @ tilt @ body_up, [0.0, 0.0, p.distance_m])
        self.T_map_body = self.target_pose(0)  # map = camera frame at frame 0, fixed to the body
        self.emitted = 0
        self.last_labels: np.ndarray | None = None  # per pixel of the last frame(labels=True)

    def _right_renderer(self) -> Renderer:
        """The stereo pair's right camera: the same lens and light, `stereo_baseline_m` to the
        right (x_right = x_left - b), so the static lab is moved into its frame once."""
        p = self.params
        self.T_right_left = se3.make(np.eye(3), [-p.stereo_baseline_m, 0.0, 0.0])
        bg = self.background.transformed(self.T_right_left) if self.background else None
        return self._renderer(bg, p.seed + 1, ir=False)

    def _renderer(self, background: SceneMesh | None, seed: int, *, ir: bool) -> Renderer:
        """A renderer of the target with this node's lens, noise and light."""
        from rvdslam.nodes.scene.render import Renderer

        p = self.params
        return Renderer(
            self.target,
            background,
            width=p.width,
            height=p.height,
            fx=p.fx,
            fy=p.fy,
            cx=p.cx,
            cy=p.cy,
            lighting=p.lighting,
            noise=p.noise,
            depth_scale=p.depth_scale,
            seed=seed,
            light_direction=p.sun_direction,
            ir=ir,
        )

    def stereo_pair(self, i: int, left: RGBDFrame) -> StereoPair:
        """Frame `i` as a stereo pair: the left image is the frame's colour."""
        right = self.right.render(self.T_right_left @ self.target_pose(i), index=i)
        K = left.K
        return StereoPair(
            seq=i,
            stamp=left.stamp,
            left=left.color,
            right=right.color,
            K_left=K,
            K_right=K,
            R=np.eye(3),
            T=self.T_right_left[:3, 3].copy(),
            gt_pose=left.gt_pose,
        )

    def spin_deg(self, i: int) -> float:
        """Spin angle of frame `i` [deg] (tumble: the initial rate times the time)."""
        return self.params.start_deg + self.params.spin_rate_dps * i / self.params.rate_hz

    def target_pose(self, i: int) -> np.ndarray:
        """T_camera_body of frame `i`: where the target is in the (fixed) camera frame."""
        return self._base @ se3.make(self.motion.rotation(i / self.params.rate_hz))

    def gt_pose(self, i: int) -> np.ndarray:
        """Ground truth T_map_camera of frame `i` (identity at frame 0)."""
        return self.T_map_body @ se3.inv(self.target_pose(i))

    def write_target(self, path: Path) -> None:
        """Write `target_in_map()` as a mesh file at `path`."""
        import open3d as o3d

        o3d.io.write_triangle_mesh(str(path), self.target_in_map())

    def target_in_map(self) -> o3d.geometry.TriangleMesh:
        """The mock-up in the map frame, with per-part colours (what `target.ply` holds)."""
        return self.target.transformed(self.T_map_body).to_o3d()

    def frame(self, i: int, labels: bool = False) -> RGBDFrame:
        """Render frame `i` (any order; the same frame for the same seed)."""
        p = self.params
        out = self.renderer.render(self.target_pose(i), index=i, labels=labels)
        images = self.ctx.in_loan("frames", depth=out.depth, color=out.color)  # sent, no copy
        frame = RGBDFrame(
            seq=i,
            stamp=i / p.rate_hz,
            **images,
            depth_scale=p.depth_scale,
            fx=p.fx,
            fy=p.fy,
            cx=p.cx,
            cy=p.cy,
            gt_pose=self.gt_pose(i),
            ir=out.ir,
        )
        if labels:
            self.last_labels = out.label  # 0 miss, 1 target, 2 background
        return frame

    def generate(self) -> Iterator[Emitted]:
        if self.params.target_path:  # before the first frame, so evaluators find it at the end
            path = self.ctx.path(self.params.target_path)
            path.parent.mkdir(parents=True, exist_ok=True)
            self.write_target(path)
        for i in range(self.n_frames):
            self.emitted = i + 1
            frame = self.frame(i)
            if self.right is None:
                yield {"frames": frame}
            else:
                yield {"frames": frame, "stereo": self.stereo_pair(i, frame)}

    def close(self) -> None:
        """Drop the renderers and the scene: the stream has ended, the run goes on."""
        self.renderer = self.right = self.background = None  # type: ignore[assignment]

    def length(self) -> int:
        return self.n_frames

    def summary(self) -> dict[str, Any]:
        p = self.params
        return {
            "frames": self.emitted,
            "planned_frames": self.n_frames,
            "rate_hz": self.rate_hz,
            "target": p.target,
            "motion": p.motion,
        }


def write_scenario(
    out_dir: str | Path,
    params: Scenario.Params | dict[str, Any] | None = None,
    progress: bool = True,
    png_compression: int = 3,
) -> dict[str, Any]:
    """Render a scenario to `out_dir` in the TUM layout (through the recorder), plus
    `target.ply` (the mock-up in the map frame) and `scenario.json` (the params). Offline, so
    PNGs are compressed a little harder than the recorder's live default. Returns a summary:
    `frames`, `path`, `bytes`, and the two nodes' summaries."""
    from rvdslam.nodes.sinks.recorder import Recorder

    out = Path(out_dir)
    source = Scenario(params)
    recorder = Recorder(path=str(out.resolve()), png_compression=png_compression)
    frames = source.generate()
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, total=source.n_frames, unit="frame", desc=f"scenario -> {out}")
    try:
        for emitted in frames:
            recorder.process("frames", emitted["frames"])
        recorder.finish()
    finally:
        recorder.close()
    source.write_target(out / "target.ply")
    meta = {
        "generator": "rvdslam scenario",
        "params": source.params.model_dump(),
        "frames": source.n_frames,
        "map": "target body frame at frame 0, coinciding with the camera frame (gt[0] = I)",
        "target_mesh": "target.ply (map frame, metres)",
    }
    (out / "scenario.json").write_text(json.dumps(meta, indent=2) + "\n")
    rec = recorder.summary()
    return {
        "frames": rec["frames"],
        "path": str(out),
        "bytes": rec["bytes"],
        "scenario": source.summary(),
        "recorder": rec,
    }
