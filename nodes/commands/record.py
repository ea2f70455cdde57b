"""`rvdslam record GRAPH`: run a graph with a recorder on a source's frames."""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import yaml

from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.runtime.cli import main as rvdslam_main
from rvdslam.runtime.graph import Graph, load_graph
from rvdslam.runtime.graph_files import resolve_graph_arg
from rvdslam.runtime.node import Source


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="rvdslam record",
        description="Run GRAPH and record the frames of one of its outputs in the TUM layout "
        "(streamed to disk as they come). By default the first source's frames. Other "
        "`rvdslam run` options (--machine, --drain, --quiet, ...) are passed on.",
        epilog="Example: rvdslam record default --set camera.duration_deg=10 --out runs/rec",
    )
    ap.add_argument("graph", help="graph file, or a shipped graph's name")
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
    ap.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="NODE.KEY=VALUE",
        help="override a param or a node's type, as in `rvdslam run`; repeatable",
    )
    ap.add_argument("--out", type=Path, help="run folder (default runs/<graph>/<timestamp>)")
    ap.add_argument("--mode", choices=("lossless", "realtime"), help="flow control")
    return ap


def first_frames_output(graph: Graph) -> str | None:
    """`node/port` of the first source's RGBDFrame output."""
    for spec in graph.nodes.values():
        if issubclass(spec.cls, Source):
            port = next((p for p, t in spec.cls.outputs.items() if issubclass(t, RGBDFrame)), None)
            if port:
                return f"{spec.name}/{port}"
    return None


RECORD_QUEUE = 64


def write_beside(original: Path, raw: dict) -> Path:
    """The graph with its recorder, written beside the original (so relative paths and
    plug-ins resolve the same), or in a temporary folder when that one is not writable."""
    text = yaml.safe_dump(raw, sort_keys=False)
    for folder in (original.parent, Path(tempfile.mkdtemp(prefix="rvdslam-record-"))):
        path = folder / f".{original.stem}.record-{os.getpid()}.yaml"
        try:
            path.write_text(text)
            return path
        except OSError:
            continue
    raise OSError(f"cannot write the recording graph beside {original} or in a temporary folder")


def main(argv: list[str]) -> int:
    """Run a graph and record its frames."""
    ap = build_parser()
    args, rest = ap.parse_known_args(argv)
    original = Path(resolve_graph_arg(args.graph))
    # validated first, as given: errors name the user's file and line, not a temporary copy
    graph = load_graph(original, overrides=args.overrides, mode=args.mode)
    source = args.source or first_frames_output(graph)
    if source is None:
        ap.error(f"{original}: no source with an RGBDFrame output; name one with --from")
    raw = yaml.safe_load(original.read_text())
    keep = source.split("/")[0]
    if keep not in raw["nodes"]:
        ap.error(f"--from {source}: {original} has no node {keep!r}")
    if "recorder" in raw["nodes"]:
        ap.error(f"{original} already has a node named 'recorder'")
    if args.only:
        raw["nodes"] = {keep: raw["nodes"][keep]}
    raw["nodes"]["recorder"] = {
        "type": "recorder",
        # lossless with room for ~2 s of a 30 Hz sensor even in a realtime graph: the recorder
        # writes in its own thread and a burst waits in the queue instead of being dropped;
        # only a full queue holds the source back (a live source then counts its drops)
        "inputs": {"frames": {"from": source, "mode": "lossless", "queue": RECORD_QUEUE}},
        "params": {"path": args.to},
    }
    raw.setdefault("name", graph.name)  # the run folder keeps the graph's name
    path = write_beside(original, raw)
    passed = [f"--set={o}" for o in args.overrides if not args.only or o.startswith(f"{keep}.")]
    passed += ["--out", str(args.out)] if args.out else []
    passed += ["--mode", args.mode] if args.mode else []
    try:
        return rvdslam_main(["run", str(path), *passed, *rest])
    finally:
        path.unlink(missing_ok=True)
