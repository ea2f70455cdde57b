"""`rvdslam eval`: trajectory and mesh metrics of files against ground truth.

The same figures as the `evaluator` node computes live (see `rvdslam.nodes.lib.evaluate`); prints
a table, optionally writes the full report as JSON. Exit 0 done, 2 a file is missing or bad.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rvdslam.nodes.lib.evaluate import evaluate_files, format_report
from rvdslam.nodes.lib.tum import TumFormatError
from rvdslam.nodes.sinks.evaluator import EvaluatorParams
from rvdslam.runtime.exits import EXIT_USAGE

# the evaluator node's defaults, so that `eval` on a run's files reproduces its metrics.json
NODE = {k: f.default for k, f in EvaluatorParams.model_fields.items()}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rvdslam eval",
        description="Evaluate an estimated trajectory (TUM format: t tx ty tz qx qy qz qw) "
        "against ground truth - ATE after alignment, RPE per frame and per second, end drift - "
        "and/or a mesh against a ground-truth mesh - accuracy (median, 95th percentile) and "
        "completeness within a tolerance. Poses are associated by nearest timestamp.",
        epilog="Example: rvdslam eval --gt data/groundtruth.txt --est runs/g/X/trajectory.txt "
        "--mesh runs/g/X/mesh.ply --gt-mesh target.ply --json metrics.json",
    )
    p.add_argument("--gt", type=Path, metavar="FILE", help="ground-truth trajectory (TUM)")
    p.add_argument("--est", type=Path, metavar="FILE", help="estimated trajectory (TUM)")
    p.add_argument("--mesh", type=Path, metavar="FILE", help="reconstructed mesh (ply, obj, stl)")
    p.add_argument(
        "--gt-mesh",
        type=Path,
        metavar="FILE",
        help="ground-truth mesh, in the ground-truth poses' frame",
    )
    p.add_argument(
        "--max-gap",
        type=float,
        default=0.02,
        metavar="S",
        help="largest timestamp difference for two poses to be associated [s] (0.02)",
    )
    p.add_argument(
        "--alignment",
        choices=("se3", "sim3", "origin", "none"),
        default=NODE["alignment"],
        help="how the estimate is aligned before ATE: Umeyama SE(3), Sim(3) with "
        f"scale, first poses made equal (origin), or none ({NODE['alignment']})",
    )
    p.add_argument(
        "--mesh-alignment",
        choices=("origin", "trajectory", "none"),
        default=NODE["mesh_alignment"],
        help="how the mesh is brought into the ground truth's frame: first pose onto first "
        "ground-truth pose (origin: both maps start at the first camera), the ATE alignment "
        f"(trajectory), or as is (none) ({NODE['mesh_alignment']}, as the evaluator node)",
    )
    p.add_argument(
        "--rpe-frames",
        type=int,
        default=NODE["rpe_delta_frames"],
        metavar="N",
        help=f"RPE pair distance [frames] ({NODE['rpe_delta_frames']})",
    )
    p.add_argument(
        "--rpe-seconds",
        type=float,
        default=NODE["rpe_delta_s"],
        metavar="S",
        help=f"RPE pair distance [s] ({NODE['rpe_delta_s']})",
    )
    p.add_argument(
        "--tolerance",
        type=float,
        default=NODE["tolerance_m"],
        metavar="M",
        help=f"distance for completeness and precision [m] ({NODE['tolerance_m']})",
    )
    p.add_argument(
        "--samples",
        type=int,
        default=NODE["samples"],
        metavar="N",
        help=f"surface points sampled per mesh ({NODE['samples']})",
    )
    p.add_argument("--json", type=Path, metavar="OUT", help="also write the full report here")
    return p


def _fail(message: str) -> int:
    print(f"rvdslam eval: error: {message}", file=sys.stderr)
    return EXIT_USAGE


def main(argv: list[str]) -> int:
    """Evaluate trajectory and mesh files against ground truth."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not (args.gt and args.est) and not (args.mesh and args.gt_mesh):
        parser.print_usage(sys.stderr)
        return _fail("give --gt and --est (trajectory), or --mesh and --gt-mesh (or all four)")
    for flag in ("gt", "est", "mesh", "gt_mesh"):
        path = getattr(args, flag)
        if path is not None and not path.is_file():
            return _fail(f"--{flag.replace('_', '-')} {path}: file not found")
    if args.max_gap <= 0 or args.tolerance <= 0 or args.rpe_frames < 1 or args.rpe_seconds <= 0:
        return _fail("--max-gap, --tolerance, --rpe-seconds must be > 0 and --rpe-frames >= 1")
    try:
        report = evaluate_files(
            args.gt,
            args.est,
            args.mesh,
            args.gt_mesh,
            args.max_gap,
            alignment=args.alignment,
            rpe_delta_frames=args.rpe_frames,
            rpe_delta_s=args.rpe_seconds,
            tolerance_m=args.tolerance,
            samples=args.samples,
            mesh_alignment_how=args.mesh_alignment,
        )
    except (TumFormatError, FileNotFoundError, ValueError) as exc:
        return _fail(str(exc))
    print(format_report(report), end="")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"report written to {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
