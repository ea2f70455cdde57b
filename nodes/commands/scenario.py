"""`rvdslam scenario --out DIR [--target NAME]`: render a scenario as a TUM RGB-D recording;
`rvdslam scenario --list` lists the target library."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import yaml
from pydantic import ValidationError

from rvdslam.nodes.drivers.scenario import Scenario, write_scenario
from rvdslam.nodes.scene.targets import TARGETS
from rvdslam.nodes.sinks.recorder import RecordingExists, remove_recording


def list_targets() -> str:
    """The target library as a table: name, what it is, what makes it easy or hard."""
    width = max(map(len, TARGETS))
    return "\n".join(f"{t.name:<{width}}  {t.summary}; {t.character}" for t in TARGETS.values())


def main(argv: list[str]) -> int:
    """Render the synthetic scenario to a recording."""
    fields = Scenario.Params.model_fields
    ap = argparse.ArgumentParser(
        prog="rvdslam scenario",
        description="Render the synthetic RACOON scenario (a target of the library spinning or "
        "tumbling in front of a Kinect v2) into a recording in the TUM layout, with ground "
        "truth and target.ply.",
        epilog="params: " + ", ".join(f"{k} (default {f.default!r})" for k, f in fields.items()),
    )
    ap.add_argument("--out", type=Path, help="output folder")
    ap.add_argument("--target", help="library body (default geo; --list shows them)")
    ap.add_argument("--list", action="store_true", help="list the target library and exit")
    ap.add_argument(
        "--set",
        dest="params",
        action="append",
        default=[],
        metavar="PARAM=VALUE",
        help="scenario param, e.g. spin_rate_dps=5 or lighting=sun_left; repeatable",
    )
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument(
        "--force", action="store_true", help="replace a recording already in --out (only its files)"
    )
    args = ap.parse_args(argv)
    if args.list:
        print(list_targets())
        return 0
    if args.out is None:
        ap.error("the following arguments are required: --out")
    params = {} if args.target is None else {"target": args.target}
    for item in args.params:
        key, eq, value = item.partition("=")
        if not eq:
            print(f"error: --set {item!r}: expected PARAM=VALUE", file=sys.stderr)
            return 2
        params[key.strip()] = yaml.safe_load(value)
    try:
        checked = Scenario.Params(**params)
    except ValidationError as exc:
        for err in exc.errors():
            key = ".".join(str(x) for x in err["loc"])
            print(f"error: scenario param {key}: {err['msg']}", file=sys.stderr)
        return 2
    if args.force:  # stale frames of an earlier, longer render must not stay behind
        remove_recording(args.out, extra=("target.ply", "scenario.json"))
    try:
        meta = write_scenario(args.out, checked, progress=not args.quiet)
    except RecordingExists as exc:
        print(f"error: {exc} (or --force to replace it)", file=sys.stderr)
        return 2
    print(json.dumps({"out": str(args.out), "frames": meta.get("frames")}))
    return 0
