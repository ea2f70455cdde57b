"""The command line of the inspection verbs (`rvdslam topics|echo|hz|param|logs`).

Parsers only: the verbs themselves (`rvdslam.runtime.inspect`, which imports Zenoh and numpy)
load when one runs, so `rvdslam --help` stays quick.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any


def _verb(call: Callable[[Any, argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """A handler that imports the verbs, runs one, and turns an InspectError into its exit code."""

    def handler(args: argparse.Namespace) -> int:
        from rvdslam.runtime import inspect

        try:
            return int(call(inspect, args) or 0)
        except inspect.InspectError as exc:
            print(f"rvdslam {args.command}: error: {exc}", file=sys.stderr)
            return exc.code

    return handler


def _print(text: str) -> int:
    print(text, end="" if text.endswith("\n") else "\n")
    return 0


def add_commands(sub: Any) -> None:
    """Add the inspection verbs to the `rvdslam` sub-parsers."""
    p = sub.add_parser("topics", help="list the topics of a running graph with rates")
    p.add_argument("--run", "--graph", dest="graph", help="run id, its beginning, or graph name")
    p.add_argument("--seconds", type=float, default=2.5, help="listen this long for rates (2.5)")
    p.set_defaults(handler=_verb(lambda i, a: _print(i.topics_table(a.graph, a.seconds))))

    p = sub.add_parser("echo", help="print the messages of a topic (NODE/PORT)")
    p.add_argument("topic", metavar="NODE/PORT")
    p.add_argument("--run", "--graph", dest="graph", help="run id, its beginning, or graph name")
    how = p.add_mutually_exclusive_group()
    how.add_argument("--once", action="store_true", help="one message, then exit")
    how.add_argument("-n", "--count", type=int, help="this many messages, then exit")
    p.add_argument("--timeout", type=float, default=10.0, help="give up after S s of silence")
    p.set_defaults(
        handler=_verb(lambda i, a: i.echo(a.graph, a.topic, 1 if a.once else a.count, a.timeout))
    )

    p = sub.add_parser("hz", help="measure the rate of a topic (NODE/PORT)")
    p.add_argument("topic", metavar="NODE/PORT")
    p.add_argument("--run", "--graph", dest="graph", help="run id, its beginning, or graph name")
    p.add_argument("--window", type=int, default=100, help="messages averaged over (100)")
    p.add_argument("--duration", type=float, help="stop after S seconds (default: Ctrl-C)")
    p.set_defaults(handler=_verb(lambda i, a: i.hz(a.graph, a.topic, a.window, a.duration)))

    p = sub.add_parser(
        "param",
        help="get or set a live param of a running node",
        description="Nodes declare which params are live (`rvdslam nodes NAME`); a new value is "
        "validated like the graph and applied between two messages.",
    )
    p.add_argument("op", choices=("get", "set"))
    p.add_argument("target", metavar="NODE.PARAM")
    p.add_argument("value", nargs="?", help="new value, as in --set (a YAML scalar)")
    p.add_argument("--run", "--graph", dest="graph", help="run id, its beginning, or graph name")
    p.set_defaults(handler=_verb(lambda i, a: i.param(a.graph, a.op, a.target, a.value)))

    p = sub.add_parser("logs", help="print a node's log file from the run folder")
    p.add_argument("node")
    p.add_argument("--run", "--graph", dest="graph", help="run id, its beginning, or graph name")
    p.add_argument("--run-dir", type=Path, help="a finished run's folder (default: the active run)")
    p.set_defaults(
        handler=_verb(lambda i, a: _print(i.log_file(a.graph, a.node, a.run_dir).read_text()))
    )
    add_draw_command(sub)


def _draw(args: argparse.Namespace) -> int:
    from rvdslam.runtime.graph import load_graph
    from rvdslam.runtime.graph_draw import draw, to_dot
    from rvdslam.runtime.graph_files import resolve_graph_arg

    graph = load_graph(resolve_graph_arg(args.graph))
    if args.dot:
        print(to_dot(graph), end="")
        return 0
    engine = draw(graph, args.out, args.engine)
    print(f"wrote {args.out} ({engine})")
    return 0


def add_draw_command(sub: Any) -> None:
    """`rvdslam graph GRAPH --out graph.png`."""
    p = sub.add_parser(
        "graph",
        help="draw a graph with its machines and process groups",
        description="Draw a graph file (or a shipped graph by name): Graphviz if `dot` is "
        "installed, else a layered layout with matplotlib.",
    )
    p.add_argument("graph", help="graph file or shipped graph name")
    p.add_argument("--out", type=Path, default=Path("graph.png"), help="png, svg or pdf")
    p.add_argument("--engine", choices=("auto", "graphviz", "matplotlib"), default="auto")
    p.add_argument("--dot", action="store_true", help="print the Graphviz DOT text instead")
    p.set_defaults(handler=_draw)
