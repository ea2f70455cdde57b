"""The `rvdslam` command line: run, check, nodes, ctl, status, and the commands plug-ins add.

Exit codes: 0 done, 1 a node failed or vanished, 2 the graph or the command line is wrong
(nothing ran), 130 interrupted (outputs flushed).
"""

from __future__ import annotations

import argparse
import ast
import importlib.util
import json
import logging
import os
import sys
from importlib.machinery import PathFinder
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rich.console import Console
from rich.markup import escape

from rvdslam.runtime.exits import EXIT_USAGE
from rvdslam.runtime.graph_errors import GraphError
from rvdslam.runtime.package import package_version

if TYPE_CHECKING:  # the graph module (pydantic, numpy) only where a graph is loaded
    from rvdslam.runtime.graph import Graph

console = Console(stderr=True, highlight=False, soft_wrap=True)
log = logging.getLogger("rvdslam")


def plugin_commands() -> dict[str, EntryPoint]:
    """Commands other packages add (`rvdslam.commands` entry points): name -> `main(argv)`."""
    return {ep.name: ep for ep in entry_points(group="rvdslam.commands")}


def module_file(name: str) -> Path | None:
    """The source file of module `name`, found without running any of its packages.

    `importlib.util.find_spec("a.b.c")` imports `a.b` first: for `rvdslam.runtime.sweep.cli`
    that was the sweep package with pydantic and numpy, 0.1 s of `rvdslam --help`.
    """
    top, *rest = name.split(".")
    spec = importlib.util.find_spec(top)
    for i in range(len(rest)):
        if spec is None or not spec.submodule_search_locations:
            return None
        spec = PathFinder.find_spec(
            ".".join([top, *rest[: i + 1]]), spec.submodule_search_locations
        )
    return Path(spec.origin) if spec is not None and spec.origin else None


def command_help(ep: EntryPoint) -> str:
    """First line of a command's docstring, read from its source: `--help` imports no command.

    Importing them all (Open3D, numba) made `rvdslam --help` take 2.6 s and 317 MB.
    """
    try:
        origin = module_file(ep.module)
        tree = ast.parse(origin.read_text()) if origin else None
    except (ImportError, OSError, SyntaxError, ValueError):
        tree = None
    funcs = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)] if tree else []
    doc = next((ast.get_docstring(f) or "" for f in funcs if f.name == ep.attr), "")
    return doc.strip().splitlines()[0].rstrip(".") if doc.strip() else ""


def add_overrides(p: argparse.ArgumentParser, help: str | None = None) -> None:
    """The `--set NODE.KEY=VALUE` option (repeatable) into `args.overrides`."""
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="NODE.KEY=VALUE",
        help=help
        or "override a param (NODE.PARAM=VALUE) or a node's type (NODE.type=OTHER); repeatable",
    )


def _graph_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("graph", help="graph file (YAML), e.g. graphs/default.yaml")
    add_overrides(p)
    p.add_argument(
        "--mode",
        choices=("lossless", "realtime"),
        help="flow control: every frame in order, or newest frame only",
    )
    p.add_argument("--machine", help="run only the nodes placed on this machine")


def _endpoint_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--hosts",
        type=Path,
        help="YAML file: machine -> {listen: ENDPOINT, control: ENDPOINT, ca: FILE, cert: FILE, "
        "key: FILE} (the files: mutual TLS, as with --certs)",
    )
    p.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="data endpoint to listen on, e.g. tcp/0.0.0.0:7447",
    )
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="data endpoint of another machine to connect to",
    )
    p.add_argument("--control-listen", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--control-connect", action="append", default=[], metavar="ENDPOINT")
    _certs_arg(
        p,
        "with --machine: link over mutual TLS as that machine, with the graph's "
        "access control (DIR from `rvdslam certs`)",
    )


def _certs_arg(p: argparse.ArgumentParser, text: str) -> None:
    p.add_argument("--certs", type=Path, metavar="DIR", help=text)


def _run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--run",
        "--graph",
        dest="run",
        help="run id, its beginning, or graph name (needed when several runs are active)",
    )
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="control endpoint of a remote run",
    )
    _certs_arg(p, "connect over mutual TLS with DIR/operator.pem (DIR from `rvdslam certs`)")
    p.add_argument("--as", dest="identity", default="operator", help=argparse.SUPPRESS)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rvdslam",
        description="Run graphs of typed nodes connected over Eclipse Zenoh, in one process "
        "or across machines.",
        epilog="Start with: rvdslam run graphs/default.yaml  |  rvdslam nodes  |  "
        "rvdslam COMMAND --help",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("--version", action="version", version=f"rvdslam {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "run",
        help="run a graph and write a run folder",
        description="Run a graph. Writes runs/<graph>/<timestamp>/ (or --out): "
        "the resolved graph.yaml, the writers' outputs, summary.json and run.log.",
    )
    _graph_args(p)
    _endpoint_args(p)
    p.add_argument("--out", type=Path, help="run folder (default runs/<graph>/<timestamp>)")
    p.add_argument(
        "--wait",
        type=float,
        default=None,
        metavar="S",
        help="give up if other machines' nodes have not appeared after S seconds",
    )
    p.add_argument(
        "--drain",
        type=float,
        default=15.0,
        metavar="S",
        help="after a stop, seconds the graph may take to drain before abort (15)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument(
        "--run-id",
        help="id in every key of this run (default: graph name + random; across machines: "
        "graph name + a hash of its machine names, the same on each)",
    )
    p.add_argument("--process", help=argparse.SUPPRESS)  # internal: a `process:` group worker
    p.add_argument("--graph-dir", type=Path, help=argparse.SUPPRESS)  # internal: for a worker

    p = sub.add_parser("check", help="validate a graph without running it")
    _graph_args(p)
    p.add_argument(
        "--show-acl",
        action="store_true",
        help="print the access control each machine (or --machine) applies under --certs",
    )

    from rvdslam.runtime.certs_cli import add_command as add_certs_command

    add_certs_command(sub)

    from rvdslam.runtime.inspect_cli import add_commands as add_inspect_commands

    add_inspect_commands(sub)  # topics, echo, hz, param, logs
    sub.add_parser("graphs", help="list the shipped graphs (run one by name: rvdslam run NAME)")
    p = sub.add_parser(
        "init",
        help="copy shipped graphs into a folder to edit",
        description="Copy shipped graphs (default: default) into DIR; the copies run as they "
        "are (relative input paths fall back to the shipped data).",
    )
    p.add_argument("dir", type=Path, help="folder to write into (made if needed)")
    p.add_argument("names", nargs="*", metavar="GRAPH", help="shipped graph names (default)")
    p.add_argument("--force", action="store_true", help="overwrite existing files")

    p = sub.add_parser("nodes", help="list node types with their ports and params")
    p.add_argument("name", nargs="?", help="show one node type in detail")

    p = sub.add_parser(
        "ctl",
        help="send a lifecycle command to a running node",
        description="Commands: start, pause, resume, reset, stop, status.",
    )
    p.add_argument("node")
    p.add_argument("cmd", choices=("start", "pause", "resume", "reset", "stop", "status"))
    _run_args(p)

    p = sub.add_parser("status", help="live table of the nodes of one run")
    _run_args(p)
    p.add_argument("--once", action="store_true", help="print one table and exit")
    p.add_argument("--json", action="store_true", help="with --once: JSON instead of a table")

    for name, ep in sorted(plugin_commands().items()):
        first = command_help(ep)
        p = sub.add_parser(name, help=first[:1].lower() + first[1:] or None, add_help=False)
        p.add_argument("rest", nargs=argparse.REMAINDER)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    from rvdslam.runtime.runs import terminal_filter

    for handler in logging.getLogger().handlers:  # run.log gets what the live display shows
        handler.addFilter(terminal_filter)
    logging.getLogger("rvdslam").setLevel(logging.INFO)  # ours at INFO, libraries' at WARNING
    commands = plugin_commands()
    if argv and argv[0] in commands:  # they parse their own arguments (and --help)
        try:
            return int(commands[argv[0]].load()(argv[1:]) or 0)
        except GraphError as exc:
            report_graph_error(exc)
            return EXIT_USAGE
    args = build_parser().parse_args(argv)
    if args.verbose:
        logging.getLogger("rvdslam").setLevel(logging.DEBUG)
    handler = getattr(args, "handler", None) or globals()[f"cmd_{args.command}"]
    try:
        return int(handler(args) or 0)
    except GraphError as exc:
        report_graph_error(exc)
        return EXIT_USAGE
    except BrokenPipeError:  # `rvdslam nodes | head`: the reader left, nothing is wrong
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no error at exit
        return 141  # 128 + SIGPIPE, as a shell reports a command whose reader went away


def report_graph_error(exc: GraphError) -> None:
    n = len(exc.issues)
    console.print(f"[red]error:[/] {exc.file}: {n} problem{'s' if n > 1 else ''}; nothing was run")
    for issue in exc.issues:
        console.print("  " + issue.format(exc.file), markup=False)


def _load(args: argparse.Namespace) -> Graph:
    from rvdslam.runtime.graph import load_graph
    from rvdslam.runtime.graph_files import resolve_graph_arg

    args.graph = resolve_graph_arg(args.graph)  # a shipped graph by name: `run default`
    graph = load_graph(args.graph, overrides=args.overrides, mode=args.mode, machine=args.machine)
    for note in graph.notes:
        console.print(f"note: {note}", markup=False)
    return graph


def cmd_check(args: argparse.Namespace) -> int:
    graph = _load(args)
    print(f"{args.graph}: ok - graph {graph.name!r}, {len(graph.nodes)} nodes, mode {graph.mode}")
    if args.show_acl:
        from rvdslam.runtime.security import access_control

        machines = [args.machine] if args.machine else graph.machine_names()
        acl = {m: access_control(graph, m) for m in machines}
        print(json.dumps(acl, indent=2))
    return 0


def cmd_certs(args: argparse.Namespace) -> int:
    from rvdslam.runtime.certs_cli import cmd_certs as run_certs

    return run_certs(args)


def _endpoints(args: argparse.Namespace, graph: Graph) -> dict[str, Any]:
    """Endpoints for this process from --listen/--connect, the hosts file or `machines:`."""
    ep = {
        "listen": list(args.listen),
        "connect": list(args.connect),
        "control_listen": list(args.control_listen),
        "control_connect": list(args.control_connect),
    }
    hosts: dict[str, Any] = dict(graph.machines)
    if args.hosts:
        from rvdslam.runtime.hosts import endpoints, load_hosts

        hosts.update(endpoints(load_hosts(args.hosts)))
    if args.machine and hosts and args.process is None:
        for name, h in hosts.items():
            h = h or {}
            data = (
                [h["listen"]] if isinstance(h.get("listen"), str) else list(h.get("listen") or [])
            )
            ctl = (
                [h["control"]]
                if isinstance(h.get("control"), str)
                else list(h.get("control") or [])
            )
            if name == args.machine:
                ep["listen"] = ep["listen"] or data
                ep["control_listen"] = ep["control_listen"] or ctl
            else:
                ep["connect"] += data
                ep["control_connect"] += ctl
    return ep


def cmd_run(args: argparse.Namespace) -> int:
    from rvdslam.runtime.executor import Executor, RunOptions
    from rvdslam.runtime.hosts import HostsError
    from rvdslam.runtime.runs import attach_log, new_run_dir, save_resolved

    graph = _load(args)
    try:
        endpoints = _endpoints(args, graph)
    except HostsError as exc:
        console.print(f"[red]error:[/] {escape(str(exc))}")
        return EXIT_USAGE
    others = set(graph.machine_names()) - {args.machine}
    if (
        args.machine
        and args.process is None
        and others
        and not (endpoints["listen"] or endpoints["connect"])
    ):
        console.print(
            f"[red]error:[/] {args.graph}: --machine {args.machine}: no endpoints to reach "
            f"{', '.join(sorted(others))}; give them in the graph's `machines:`, a --hosts file, "
            "or --listen/--connect"
        )
        return EXIT_USAGE
    out = args.out or new_run_dir(graph.name, args.machine)
    from rvdslam.runtime import node_logs

    node_logs.attach(Path(out), graph.nodes)  # logs/<node>.log, for `rvdslam logs NODE`
    if args.process is None:
        save_resolved(graph, out)
        attach_log(out)
        if not args.quiet:
            console.print(f"run folder: {out}", markup=False)
    try:
        security = run_security(args, graph, endpoints)
    except ValueError as exc:
        console.print(f"[red]error:[/] {escape(str(exc))}")
        return EXIT_USAGE
    opts = RunOptions(
        out_dir=Path(out),
        security=security,
        certs=args.certs,
        hosts=args.hosts,
        run_id=run_id_for(graph, args),
        machine=args.machine,
        process=args.process,
        graph_dir=args.graph_dir,
        wait_s=args.wait if args.process is None else (args.wait or 60.0),
        drain_s=args.drain,
        quiet=args.quiet,
        **endpoints,
    )
    code = Executor(graph, opts).run()
    if args.process is None and not args.quiet:
        _print_outcome(Path(out), code)
    return code


def _print_outcome(out: Path, code: int) -> None:
    try:
        summary = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        from rvdslam.runtime.files import free_space_note

        console.print(f"no summary written in {out} ({free_space_note(out / 'summary.json')})")
        return
    for failure in summary.get("failures", []):  # logged in full above: one line each here
        first, _, rest = str(failure["message"]).partition("\n")
        more = " (details above and in run.log)" if rest.strip() else ""
        console.print(f"[red]failure:[/] {escape(first)}{more}", markup=True)
    if code == EXIT_USAGE:
        console.print("nothing ran: fix the node's params or inputs above and run again")
        return
    console.print(
        f"{summary['status']} in {summary['duration_s']:.1f} s (exit {code}); outputs in {out}",
        markup=False,
    )
    from rvdslam.runtime.results import metrics_table
    from rvdslam.runtime.runs import FILE_ONLY

    table = metrics_table(summary)
    print(table, end="", flush=True)  # the headline figures, last on stdout
    log.info(  # and in run.log
        "%s in %.1f s (exit %d)\n%s",
        summary["status"],
        summary["duration_s"],
        code,
        table,
        extra={FILE_ONLY: True},
    )


def cmd_graphs(args: argparse.Namespace) -> int:
    from rvdslam.runtime.graph_files import graphs_table

    print(graphs_table())
    return 0


def cmd_init(args: argparse.Namespace) -> int:
    from rvdslam.runtime.graph_files import InitError, init_folder

    try:
        written = init_folder(args.dir, args.names, args.force)
    except InitError as exc:
        console.print(f"[red]error:[/] {exc}", markup=True)
        return EXIT_USAGE
    for path in written:
        print(f"wrote {path}; run it: rvdslam run {path}")
    return 0


def cmd_nodes(args: argparse.Namespace) -> int:
    from rvdslam.runtime.nodeinfo import describe, overview
    from rvdslam.runtime.registry import UnknownNodeType

    try:
        print(describe(args.name) if args.name else overview())
    except UnknownNodeType as exc:
        console.print(f"[red]error:[/] {exc}" + (f" ({exc.hint})" if exc.hint else ""))
        return EXIT_USAGE
    return 0


def run_security(
    args: argparse.Namespace, graph: Graph, endpoints: dict[str, list[str]]
) -> dict[str, Any]:
    """Zenoh TLS and access-control config for `--certs`; a warning for plain TCP off loopback."""
    from rvdslam.runtime.hosts import load_hosts, tls_files
    from rvdslam.runtime.security import (
        CertError,
        TlsFiles,
        plain_off_loopback,
        session_security,
    )

    files = None
    if args.hosts and args.machine:  # the TLS files of this machine, if the hosts file names them
        files = tls_files(args.hosts, load_hosts(args.hosts), args.machine)
    if args.certs is None and files is None:
        exposed = plain_off_loopback(endpoints["listen"] + endpoints["control_listen"])
        if exposed:
            log.warning(
                "listening on %s without TLS: anyone who reaches it can read, publish and control "
                "(see `rvdslam certs` and run --certs)",
                ", ".join(exposed),
            )
        return {}
    if not args.machine:
        raise ValueError("--certs needs --machine: the certificate is the machine's")
    try:
        where: Path | TlsFiles | None = args.certs or files
        assert where is not None  # one of them, as checked above
        return session_security(where, args.machine, graph)
    except CertError as exc:
        raise ValueError(str(exc)) from exc


def run_id_for(graph: Graph, args: argparse.Namespace) -> str:
    """The run id: given, or fresh on one host, or the same on every machine of a split run."""
    import hashlib

    from rvdslam.runtime import keys

    if args.run_id:
        return keys.check_name("run id", args.run_id)
    if args.machine:
        digest = hashlib.sha256(" ".join([graph.name, *graph.machine_names()]).encode())
        return f"{graph.name}-{digest.hexdigest()[:6]}"
    return keys.new_run_id(graph.name)


def _open_run(args: argparse.Namespace) -> tuple[Any, str] | int:
    """A session to the one run addressed, or the exit code after printing why there is none."""
    from rvdslam.runtime.active import StateDirError
    from rvdslam.runtime.control import RunChoiceError, open_run
    from rvdslam.runtime.keys import NameRefused
    from rvdslam.runtime.security import CertError, tls_config

    try:
        security = tls_config(args.certs, args.identity) if args.certs else None
        return open_run(args.run, args.connect, security)
    except (RunChoiceError, NameRefused, StateDirError, CertError) as exc:
        console.print(f"[red]error:[/] {escape(str(exc))}")
        return exc.code if isinstance(exc, RunChoiceError) else EXIT_USAGE


def cmd_ctl(args: argparse.Namespace) -> int:
    from rvdslam.runtime.control import send_command
    from rvdslam.runtime.keys import NameRefused, check_name

    try:
        check_name("node", args.node)
    except NameRefused as exc:
        console.print(f"[red]error:[/] {escape(str(exc))}")
        return EXIT_USAGE
    opened = _open_run(args)
    if isinstance(opened, int):
        return opened
    session, run = opened
    try:
        replies = send_command(args.node, args.cmd, run=run, session=session)
    finally:
        session.close()
    if not replies:
        console.print(f"[red]error:[/] run {escape(run)}: no node {args.node!r} answered")
        return 1
    for r in replies:
        print(
            json.dumps(r)
            if args.cmd == "status"
            else f"{r.get('run')}/{r.get('node')}: {r.get('command', args.cmd)} -> "
            f"{_state_after(args.cmd, r)}"
            + ("" if r.get("ok", True) else f" (not applied: {r.get('error', 'busy')})")
        )
    return 0 if all(r.get("ok", True) for r in replies) else 1


def _state_after(cmd: str, reply: dict[str, Any]) -> str:
    """The state a command leads to: a stop is graceful, so a running node is `stopping`."""
    state = str(reply.get("state"))
    if cmd == "stop" and state in ("running", "paused", "idle"):
        return f"stopping (was {state}: a source ends its stream, the graph drains)"
    return state


def cmd_status(args: argparse.Namespace) -> int:
    from rvdslam.runtime import telemetry

    opened = _open_run(args)
    if isinstance(opened, int):
        return opened
    session, run = opened
    try:
        if args.once:
            statuses = telemetry.collect(session, run, seconds=1.5)
            if args.json:
                print(json.dumps(statuses, indent=2))
            elif statuses:
                wide = Console(width=None if sys.stdout.isatty() else 160)
                wide.print(telemetry.table(statuses, run))
            else:
                print(f"run {run}: no node status heard")
        else:
            telemetry.watch(session, run)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    sys.exit(main())
