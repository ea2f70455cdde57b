"""`rvdslam record GRAPH`: run a graph with a recorder on a source's frames."""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import yaml

from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.runtime.cli import main as rvdslam_main
from rvdslam.runtime.graph import load_graph
from rvdslam.runtime.node import Source


def main(argv: list[str]) -> int:
    """Run a graph and record its frames."""
    ap = argparse.ArgumentParser(
        prog="rvdslam record",
        description="Run GRAPH and record the frames of one of its outputs in the TUM layout "
        "(streamed to disk as they come). By default the first source's frames.",
    )
    ap.add_argument("graph", type=Path)
    ap.add_argument(
        "--from",
        dest="source",
        metavar="NODE/PORT",
        help="which output to record (default: the first source's RGBDFrame output)",
    )
    ap.add_argument("--to", default="recording", help="folder, relative to the run folder")
    ap.add_argument(
        "--only",
        action="store_true",
        help="run only the recorded source and the recorder, not the rest of the graph",
    )
    args, rest = ap.parse_known_args(argv)
    graph = load_graph(args.graph)
    source = args.source
    if source is None:
        for spec in graph.nodes.values():
            if issubclass(spec.cls, Source):
                port = next(
                    (p for p, t in spec.cls.outputs.items() if issubclass(t, RGBDFrame)), None
                )
                if port:
                    source = f"{spec.name}/{port}"
                    break
    if source is None:
        ap.error(f"{args.graph}: no source with an RGBDFrame output; name one with --from")
    raw = yaml.safe_load(args.graph.read_text())
    keep = source.split("/")[0]
    if keep not in raw["nodes"]:
        ap.error(f"--from {source}: {args.graph} has no node {keep!r}")
    if "recorder" in raw["nodes"]:
        ap.error(f"{args.graph} already has a node named 'recorder'")
    if args.only:
        raw["nodes"] = {keep: raw["nodes"][keep]}
    raw["nodes"]["recorder"] = {
        "type": "recorder",
        "inputs": {"frames": source},
        "params": {"path": args.to},
    }
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / args.graph.name
        path.write_text(yaml.safe_dump(raw, sort_keys=False))
        return rvdslam_main(["run", str(path), *rest])
