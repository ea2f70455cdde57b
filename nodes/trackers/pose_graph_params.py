"""The pose graph's parameters: key-frame choice, key-frame clouds, edge and frame refinement,
loop verification and the optimiser.

RMSE limits are in units of the noise an aligned pair shows at its depth
(`alignment.rmse_limit`: the sensor's axial noise and half a voxel), separately for edges,
frame refinement and loops, so a 640x480 room at 1.8 m and a target at 2 m are judged by their
own noise instead of one 8 mm.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from rvdslam.runtime.node import Params


class PoseGraphParams(Params):
    keyframe_deg: float = Field(
        5.0, gt=0, le=90, description="new key frame after this rotation since the last [deg]"
    )
    keyframe_m: float = Field(
        0.2, gt=0, description="new key frame after this translation since the last [m]"
    )
    keyframe_overlap: float = Field(
        0.7, ge=0, le=1, description="new key frame when the overlap with the last drops below"
    )
    voxel_size: float = Field(
        0.01, gt=0, le=0.1, description="key-frame cloud voxel size for ICP [m]"
    )
    # 54k: stride 2 at 512x424, as measured for the targets (stride 3 raised loop RMSE on
    # the cubesat from 6.3 to 8.8 mm); 640x480 gets stride 2 as well
    cloud_pixels: int = Field(
        54_000, ge=100, description="key-frame clouds from about this many pixels (a stride) [1]"
    )
    cloud_max_points: int = Field(
        10_000, ge=100, description="key-frame clouds of more points get a coarser voxel [1]"
    )
    frame_pixels: int = Field(
        13_000, ge=100, description="frame refinement: ICP of about this many pixels [1]"
    )
    depth_max: float = Field(3.0, gt=0, description="depth beyond this is ignored [m]")
    refine_edges: bool = Field(
        True, description="refine odometry edges by key frame to key frame ICP"
    )
    edge_max_dist: list[float] = Field(
        [0.05, 0.02],
        min_length=1,
        description="ICP correspondence distances for odometry edges, coarse to fine [m]",
    )
    edge_max_correction_m: float = Field(
        0.1, gt=0, description="an edge refinement moving the view's centroid more is refused [m]"
    )
    edge_max_correction_deg: float = Field(
        10.0, gt=0, description="... or rotating it more than this [deg]"
    )
    edge_min_fitness: float = Field(
        0.4, ge=0, le=1, description="edge / frame refinement accepted at ICP fitness at least"
    )
    # model tracker on the cubesat: its key-frame steps were wrong by 0.36 deg on average,
    # ICP's by 0.23, yet chaining ICP's ended worse (ATE 13.6 -> 22.6 mm): a frame-to-model
    # tracker's errors do not add up. Corrections below these say the two agree.
    edge_verify_deg: float = Field(
        4.0,
        ge=0,
        description="a local edge correcting the chain of checked edges by more is refused "
        "(the upper stage at 60 deg/s: such local edges, 4-10 deg, were wrong) [deg]",
    )
    edge_degenerate_ratio: float = Field(
        3e-3,
        ge=0,
        lt=1,
        description="an edge's ICP answer and information are kept only in directions "
        "carrying at least this fraction of the strongest's information; the tracker's step "
        "decides the others [1]",
    )
    edge_agree_m: float = Field(
        0.01,
        ge=0,
        description="edge refinement moving the view's centroid less keeps the "
        "tracker's step (they agree within the noise) [m]",
    )
    edge_agree_deg: float = Field(0.5, ge=0, description="... and rotating it less than this [deg]")
    # `alignment.rmse_limit` at 2 sigmas: 15.7 mm at 2 m (the targets' right edges: 5-9 mm),
    # 14 mm at the room's 1.8 m, where the fixed 8 mm refused 52 of 57 edge refinements
    # (median 9.1 mm, issue 12)
    edge_rmse_sigmas: float = Field(
        2.0, gt=0, description="edge refinement accepted at RMSE at most this many noise sigmas"
    )
    frame_rmse_sigmas: float = Field(
        2.0, gt=0, description="frame refinement accepted at RMSE at most this many sigmas"
    )
    # Off: over one revolution at 10 deg/s (model_tracker and rgbd_odometry, all library
    # targets) frame ICP made no case better (cubesat 14.9 -> 14.2 mm ATE, debris 9.8 -> 8.8,
    # upper_stage 45.7 -> 44.2 without it) and was most of the per-frame cost. KISS-ICP is
    # the exception (geo 7.8 -> 13.5 mm, box_wing 8.2 -> 13.5 without it, the same study):
    # graphs/pose_graph_kiss_icp.yaml turns it on.
    refine_frames: bool = Field(
        False,
        description="align every frame to its key frame by ICP (off: tracker's relative pose)",
    )
    local_edges: int = Field(
        2, ge=0, le=10, description="extra edges to the key frames before the previous [1]"
    )
    # A frame-to-model tracker is measured against its fused model: its relative pose between
    # key frames i and i+k has about the same error for any k. On the upper stage its pose
    # stayed within 2 deg of the truth all revolution, while key-frame ICP edges that replaced
    # its steps added up to 6.3 deg of roll (docs/results.md, "Generalisation"). Replayed on the
    # model tracker's runs at 10 deg/s before the global refinement existed
    # (`bench/pose_graph_replay.py`), chained -> anchored (12 edges at weight 10, in the
    # directions below 0.02): upper_stage 44.2 -> 29.5 mm ATE
    # (odometry 26.1), geo 3.5 -> 3.5, box_wing 5.8 -> 5.2, cubesat 14.2 -> 10.8, debris
    # 8.8 -> 8.8; weight 3: upper_stage 34.5 mm. At full rank (every direction) weight 3 held
    # the tracker's own error in (debris 59.2, geo 11.6 mm).
    tracker_poses: Literal["chained", "anchored"] = Field(
        "chained",
        description="anchored: the tracker's poses do not accumulate error (frame to model, "
        "model_tracker), and each key frame gets `anchored_edges` edges carrying them; "
        "chained: frame to frame (difodo, kiss_icp, rgbd_odometry)",
    )
    anchored_edges: int = Field(
        12,
        ge=0,
        le=20,
        description="anchored tracker: edges from a new key frame to the key frames 2.."
        "this many back, each the tracker's relative pose [1]",
    )
    anchored_ratio: float = Field(
        0.02,
        ge=0,
        lt=1,
        description="anchored tracker: its edges claim the directions where the clouds' "
        "alignment carries less than this fraction of the strongest's information; with no "
        "loop kept, a tracker whose errors cancel keeps them (`cancel_ratio`) [1]",
    )
    anchored_weight: float = Field(
        10.0,
        ge=0,
        description="anchored tracker: each such edge's information relative to a step "
        "edge's (the same for every span: the error does not grow with it) [1]",
    )
    cancel_horizon: int = Field(
        12,
        ge=1,
        description="no loop kept: ICP's corrections of the tracker's steps summed over this "
        "many steps tell whether its errors cancel (`nodes/lib/step_errors.py`) [1]",
    )
    # At 12 steps (`nodes/lib/step_errors.py`): the model tracker on the nutating stage 0.69
    # (its graph 67.9 -> 25.8 mm, odometry 28.0), at 20 deg/s 0.75 (66.8 -> 35.0, odometry
    # 35.8; at 8 steps it read 1.02 and was missed), KISS-ICP there 4.25 (its steps' 91.1 mm
    # kept, odometry 1,151), RGB-D odometry on the sphere 0.84 (484 -> 451, odometry 475;
    # 0.92 at 16 steps); the ratio is noisy at a revolution's 60-70 steps (about 0.35 either
    # side of 1 for independent errors at 8), so the bound sits below 1
    cancel_ratio: float = Field(
        0.85,
        ge=0,
        description="no loop kept: below this variance ratio the tracker's errors cancel, and "
        "the refined steps keep its motion where the clouds are weak (`anchored_ratio`) [1]",
    )
    loop_angle_deg: float = Field(
        25.0, gt=0, le=90, description="loop candidate: viewing directions within this [deg]"
    )
    loop_min_travel_deg: float = Field(
        90.0, ge=0, description="loop candidate: at least this much rotation travelled since [deg]"
    )
    loop_candidates: int = Field(
        2, ge=1, le=10, description="loop candidates checked per key frame (closest first) [1]"
    )
    loop_max_dist: list[float] = Field(
        [0.08, 0.04, 0.02],
        min_length=1,
        description="loop ICP correspondence distances, coarse to fine [m]",
    )
    loop_min_fitness: float = Field(
        0.4, ge=0, le=1, description="loop accepted when ICP fitness (finest level) is at least"
    )
    # 1 sigma: 7.9 mm at 2 m, the fixed 8 mm the target study was tuned with
    loop_rmse_sigmas: float = Field(
        1.0, gt=0, description="loop accepted when ICP inlier RMSE is at most this many sigmas"
    )
    loop_max_correction_m: float = Field(
        0.3, gt=0, description="loop refused when ICP moves the view's centroid more [m]"
    )
    loop_max_correction_deg: float = Field(
        5.0,
        gt=0,
        description="loop refused when ICP rotates the predicted pose more than this plus "
        "`loop_drift_fraction` of the rotation travelled since the matched key frame [deg]",
    )
    # Issue 12: true loops on the stage needed 29 deg after one revolution of degenerate
    # odometry; 0.1 of the travel (36 deg a revolution) admits them where 20 deg did not.
    loop_drift_fraction: float = Field(
        0.1, ge=0, le=1, description="odometry rotation drift allowed per degree travelled [1]"
    )
    loop_degenerate_ratio: float = Field(
        3e-3,
        ge=0,
        lt=1,
        description="loop refused when its alignment's weakest direction carries less than "
        "this fraction of the strongest's information (ill-conditioned) [1]",
    )
    loop_starts_deg: list[float] = Field(
        [-60.0, 60.0],
        description="corroboration: ICP again from the guess turned this much about the "
        "target's view axis; a different answer as good as the first is ambiguity [deg]",
    )
    loop_flip_starts: bool = Field(
        True,
        description="corroboration: also from the guess turned 180 deg about each principal "
        "axis of the matched cloud (a near-symmetric body's mirror-like match)",
    )
    loop_agree_deg: float = Field(
        3.0, gt=0, description="corroboration: answers within this agree [deg]"
    )
    edge_prune_threshold: float = Field(
        0.25, gt=0, lt=1, description="optimiser: loop edges with line-process weight below go"
    )
    preference_loop_closure: float = Field(
        2.0, ge=0, description="optimiser: weight of loop edges against odometry edges"
    )
    max_iterations: int = Field(100, ge=1, description="optimiser iterations [1]")
    # Global refinement at the end of the stream (`nodes/lib/graph_refinement.py`)
    refine_graph: bool = Field(
        True,
        description="at the end of the stream, once a loop is closed: align every key frame "
        "to every key frame it overlaps, from the optimised poses, and optimise again",
    )
    refine_angle_deg: float = Field(
        20.0, gt=0, le=90, description="refinement: pairs with viewing directions within [deg]"
    )
    refine_max_dist: list[float] = Field(
        [0.02], min_length=1, description="refinement ICP distances, coarse to fine [m]"
    )
    refine_max_correction_deg: float = Field(
        2.0,
        gt=0,
        description="refinement: a pair's ICP turning the optimised guess more is refused [deg]",
    )
    refine_rounds: int = Field(1, ge=1, le=10, description="refinement rounds at most [1]")
    refine_min_move_deg: float = Field(
        0.05, ge=0, description="refinement stops once no key frame turns more than this [deg]"
    )
    refine_interpolate: bool = Field(
        True,
        description="after the refinement, frames between key frames on the geodesic between "
        "their refined key frames, by time (off: the tracker's pose relative to its key frame)",
    )
    # 3.2-5.6 pairs a key frame on every library target but the sphere, whose views all
    # look alike to the graph (2,314 pairs for 139 key frames, 115 s of CPU)
    refine_pairs_per_keyframe: float = Field(
        6.0,
        gt=0,
        description="refinement: at most this many pairs per key frame, closest "
        "viewing directions first [1]",
    )
    # Motion prior at the end of the stream, after the refinement, so once a loop is closed
    # (`nodes/lib/motion_prior.py`). Replayed on the model tracker's runs of the 10 deg/s
    # study (`bench/pose_graph_replay.py`), ATE: upper_stage 24.9 -> 10.5 mm (end 6.9 mm /
    # 0.19 -> 1.4 mm / 0.04 deg), cubesat 5.46 -> 4.85 (the whole study rerun with DIFODO's
    # strict arithmetic too: 14.6 and 4.98 mm, docs/results.md, "Generalisation"), geo, box_wing,
    # debris unchanged (no direction below the ratio); ratio 0.005 span 6 weight 10:
    # upper_stage 12.8, cubesat 4.90, sphere 1,022 mm (999 without); ratio 0.008: upper_stage
    # 9.2 but end 5.5 mm, cubesat 3.9 but end 2.0 mm; ratio 0.02 qualified no upper_stage key
    # frame for the fit (its clouds: 3e-3 to 1.4e-2). Without a loop it made the tumbling stage
    # worse (model tracker end drift 87.0 mm / 2.96 deg -> 277.9 mm / 8.40 deg at weight 0.07,
    # KISS-ICP 414 -> 617 mm), though it brought RGB-D odometry's sphere to 131 mm (484).
    motion_prior: bool = Field(
        True,
        description="after a kept refinement (`refine_graph`, once a loop is closed): fit one "
        "constant twist to the key frames whose clouds constrain every direction, and add edges "
        "carrying it where the clouds are weak",
    )
    prior_span: int = Field(
        12, ge=1, le=30, description="motion prior: edges to the key frames up to this many on [1]"
    )
    prior_min_steps: int = Field(
        5, ge=1, description="motion prior: fitted only from at least this many key-frame steps [1]"
    )
    prior_ratio: float = Field(
        0.005,
        ge=0,
        lt=1,
        description="motion prior: a key frame qualifies for the fit's start and its misfit "
        "when its own cloud constrains every direction by this fraction of the strongest [1]",
    )
    # The third-weakest direction of a key frame's own cloud, relative to its strongest
    # (model tracker, the 10 deg/s study): the bare sphere 4.9e-3 to 1.2e-2 (35 of 86 key
    # frames), its other 51 (the stub in view) 1.4e-2 to 3.0e-2, every other library target
    # and the room 4.1e-2 (cubesat) and more
    prior_free_ratio: float = Field(
        0.015,
        ge=0,
        lt=1,
        description="motion prior: a key frame whose own cloud's directions below this "
        "fraction of the strongest span every rotation (`Constraint.observes_rotation`) "
        "takes its rotation from the model whatever the fit's misfit (reported as inferred) [1]",
    )
    # Replayed on the 10 deg/s study's sphere (model tracker; every edge before: no prior,
    # 1,179 mm): 1 deg 26.1 mm, 114 mm / 2.0 deg; 3 deg 39.2 mm, 162 mm / 3.6 deg
    prior_fit_gate_deg: float = Field(
        1.0,
        gt=0,
        le=180,
        description="motion prior: when some key frames observe no rotation "
        "(`prior_free_ratio`), the twist is fitted only to the edges whose relative pose the "
        "key-frame steps' median twist predicts to within this rotation [deg]",
    )
    # The stage's pairs leave roll at 3e-3 to 1.4e-2 of the strongest direction, side views
    # included, and those side views' roll errors added up to 1.5 deg in the refined graph;
    # replayed on the 10 deg/s study's model-tracker runs with the fit to the edges (ATE, end
    # drift): claim 0.02 weight 1000 upper_stage 2.64 mm, 0.65 mm / 0.07 deg, cubesat 3.34 mm;
    # weight 300 3.69 mm, 4.09 mm / 0.12 deg and 3.23 mm; weight 100 5.80 mm, 7.2 mm; claim
    # 0.01 weight 300 4.09 mm, end 5.4 mm; the old claim 0.005 weight 30 13.5 mm. geo and
    # debris have no pair below 0.02 and are unchanged. With the fit true to the run (the true
    # twist) the old claim 0.005 weight 30 still left upper_stage at 14.5 mm.
    prior_claim_ratio: float = Field(
        0.02,
        ge=0,
        lt=1,
        description="motion prior: an edge claims the directions its clouds' alignment "
        "constrains by less than this fraction of the strongest direction's information [1]",
    )
    prior_weight: float = Field(
        1000.0,
        gt=0,
        description="motion prior: an edge's information relative to its clouds' in the "
        "directions it claims, for a perfect fit [1]",
    )
    prior_misfit_deg: float = Field(
        1.0,
        gt=0,
        description="motion prior: the fit's misfit (median rotation of the graph's relative "
        "poses from the model's) at which its weight halves [deg]",
    )
    # Misfits on the 10 deg/s spin study 0.05-0.44 deg, on the tumbling geo 2.8 (its graph
    # went 2.46 -> 18.6 mm with the prior at weight 1000 x 0.11), the sphere's stub span 4.9
    prior_max_misfit_deg: float = Field(
        1.0, gt=0, description="motion prior: none when the fit's misfit is larger [deg]"
    )
