"""The executor: runs this process's share of a graph and supervises it to the end.

One data session and one control session per process (control gets its own link so commands
are never stuck behind saturated data: head-of-line blocking; docs/architecture.md). Each
node runs in its own thread; `process:` groups run as child processes of the main one;
`machine:` nodes run where `rvdslam run --machine NAME` was started. A run ends when every
local node has drained its inputs, on Ctrl-C / SIGTERM (sources stop, the rest drains), when a
node fails, or when a node of another process or machine vanishes - for a node of another
machine, only once it has been gone longer than its links' `outage_s` (within it the link
resumes by itself, lossless outputs to it wait in a `Backlog`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import psutil
import zenoh

from rvdslam.runtime import active, control, keys, telemetry
from rvdslam.runtime.backlog import Backlog
from rvdslam.runtime.bus import Inlet, InletGroup, Outlet, free_tcp_endpoint, open_session
from rvdslam.runtime.codec import NONE
from rvdslam.runtime.exits import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from rvdslam.runtime.files import write_text_atomic
from rvdslam.runtime.fingerprint import differences, fingerprint
from rvdslam.runtime.graph import TELEMETRY, Graph, NodeSpec
from rvdslam.runtime.lifecycle import NodeRunner, State, settled
from rvdslam.runtime.node import NodeContext, Source
from rvdslam.runtime.progress import RunProgress

log = logging.getLogger("rvdslam")


def settled_count(text: str) -> int | None:
    """A sibling's answer to the settled query: a count of messages (an int >= 0) or null
    (one of its nodes holds a message); anything else raises ValueError, so a malformed or
    hostile reply counts as no answer and cannot fail the run (a string once would have:
    the total is a sum)."""
    value = json.loads(text)
    if value is None or (type(value) is int and value >= 0):
        return value
    raise ValueError(f"not a message count: {text[:40]!r}")


@dataclass
class RunOptions:
    """Where this process sits in the run."""

    out_dir: Path
    # in every key expression of the run, so runs never hear each other
    run_id: str = field(default_factory=lambda: keys.new_run_id("run"))
    machine: str | None = None  # run only the nodes placed on this machine
    process: str | None = None  # worker: run only this process group
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    control_listen: list[str] = field(default_factory=list)
    control_connect: list[str] = field(default_factory=list)
    wait_s: float | None = None  # how long to wait for other processes' nodes (None: forever)
    drain_s: float = 15.0  # after a stop, how long the graph may drain before it is aborted
    quiet: bool = False
    security: dict[str, Any] = field(default_factory=dict)  # Zenoh config: TLS, access control
    certs: Path | None = None  # where `security` came from, for the process groups
    hosts: Path | None = None  # or the hosts file that named the TLS files
    graph_dir: Path | None = None  # the graph file's folder (a worker's graph is a copy)


class NodeBuildError(Exception):
    """A node refused its params or inputs while being built; nothing has run."""


class Executor:
    """Runs the nodes of `graph` that belong to this process; `run()` returns an exit code."""

    def __init__(self, graph: Graph, opts: RunOptions) -> None:
        self.graph, self.opts = graph, opts
        self.local: list[NodeSpec] = [
            n
            for n in graph.nodes.values()
            if (opts.machine is None or n.machine == opts.machine) and n.process == opts.process
        ]
        in_scope = [
            n for n in graph.nodes.values() if opts.machine is None or n.machine == opts.machine
        ]
        self.child_groups = (
            sorted({n.process for n in in_scope if n.process}) if opts.process is None else []
        )
        # the other processes of this machine, as `_process_label` names them
        self.siblings = {self._label(n.process) for n in in_scope} - {self._process_label()}
        self.remote = [n.name for n in graph.nodes.values() if n not in self.local]
        self.runners: dict[str, NodeRunner] = {}
        self.failures: list[dict[str, Any]] = []  # {time, message}
        self._rss_start = self._rss_peak = 0.0
        self.interrupted = False
        self._changed = threading.Condition()
        self._alive: set[str] = set()
        self._done: set[str] = set()
        self._children: dict[str, subprocess.Popen] = {}
        self._feeds: list[telemetry.Feed] = []
        self.build_error: str | None = None
        self._stopping_since: float | None = None
        self._started_at = time.time()
        self._resolved = graph.to_dict()
        self._fingerprint = fingerprint(self._resolved)
        self.producers: dict[str, str] = {}  # remote node -> Zenoh id of its data session
        self.producer_pids: dict[str, int] = {}  # ... and its process, if on this host
        self._outages: dict[str, float] = {}  # node of another machine -> when it went away

    def _label(self, process: str | None) -> str:
        """`machine.process` of group `process` of this machine (None: the main process)."""
        return f"{self.opts.machine or 'host'}.{process or 'main'}"

    def _process_label(self) -> str:
        return self._label(self.opts.process)

    def info(self) -> dict[str, Any]:
        """Who this process is, for `rvdslam ctl/status` and the other machines of the run."""
        o = self.opts
        return {
            "run": o.run_id,
            "graph": self.graph.name,
            "machine": o.machine,
            "process": o.process,
            "nodes": list(self.runners),
            "control": o.control_listen,
            "data": o.listen,  # `rvdslam echo` and `hz` tap the data here
            "out_dir": str(o.out_dir),
            "zid": str(self.data.zid()),
            "pid": os.getpid(),  # who may ring a doorbell of this host (`runtime.doorbell`)
            "fingerprint": self._fingerprint,
            "resolved": self._resolved,
        }

    # --- set-up -----------------------------------------------------------------------
    def _open_sessions(self) -> None:
        o = self.opts
        # under TLS, the process's own loopback endpoints are TLS too: no way around it
        proto = "tls" if o.security else "tcp"
        if not o.listen:  # for process groups, and for `rvdslam echo` and `hz` to tap the data
            o.listen = [free_tcp_endpoint().replace("tcp/", f"{proto}/", 1)]
        if not o.control_listen:  # always reachable by `rvdslam ctl` and `rvdslam status`
            o.control_listen = [free_tcp_endpoint().replace("tcp/", f"{proto}/", 1)]
        # across machines, no shared memory: on one host (tests, a bench through a proxy) Zenoh
        # would hand large samples over in shared memory and bypass the link entirely
        # `shared_memory: false` in the graph: bytes between the processes of one host too
        shm = o.machine is None and self.graph.shared_memory
        self.data = open_session(o.listen, o.connect, shm=shm, security=o.security)
        self.ctl = open_session(o.control_listen, o.control_connect, shm=False, security=o.security)

    def _graph_dir(self) -> Path | None:
        """Where relative input paths resolve (`NodeContext.input_path`): the graph's folder."""
        if self.opts.graph_dir is not None:
            return self.opts.graph_dir
        return Path(self.graph.file).resolve().parent if self.graph.file != "<graph>" else None

    def _build(self) -> None:
        g = self.graph
        for spec in self.local:
            ctx = NodeContext(
                name=spec.name,
                graph=g.name,
                mode=g.mode,
                out_dir=self.opts.out_dir,
                log=logging.getLogger(f"rvdslam.{spec.name}"),
                graph_dir=self._graph_dir(),
                read_outputs=frozenset(p for p in spec.cls.outputs if g.consumers(spec.name, p)),
            )
            try:
                node = spec.build(ctx)
            except Exception as exc:  # bad input found by the node itself (a missing file, ...)
                raise NodeBuildError(f"node {spec.name!r} ({spec.type}): {exc}") from exc
            group = InletGroup()
            for port, i in spec.inputs.items():
                if i.source_node == TELEMETRY:  # every node's status, fed from the control plane
                    inlet = Inlet(None, TELEMETRY, "realtime", 256, group.wake, ends_stream=False)
                    self._feeds.append(telemetry.Feed(self.ctl, self.opts.run_id, inlet))
                else:
                    key = keys.data(self.opts.run_id, i.source_node, i.source_port)
                    accepts = spec.cls.inputs.get(port)
                    inlet = Inlet(
                        self.data,
                        key,
                        i.mode,
                        i.queue,
                        group.wake,
                        accepts=accepts if isinstance(accepts, type) else None,
                        # the node's thread reads Zenoh's queue itself (lossless only)
                        direct=len(spec.inputs) == 1 and i.source_node in self.remote,
                    )
                    if i.source_node not in self.remote:  # local: every remote sample is forged
                        inlet.screen.expect(None)
                group.inlets[port] = inlet
            outlets = {
                port: Outlet(
                    self.data,
                    keys.data(self.opts.run_id, spec.name, port),
                    spec.compress.get(port, NONE),
                    realtime=self._realtime_only(spec.name, port),
                )
                for port in spec.cls.outputs
            }
            ctx.lender = lambda port, arrays, outlets=outlets: outlets[port].lend(**arrays)
            for port, outlet in outlets.items():
                if self._may_go_down(spec.name, port):
                    outlet.backlog = Backlog(outlet.publish, outlet.matched)
            paced = (
                isinstance(node, Source)
                and g.mode == "realtime"
                and bool(getattr(node, "paced", True))
            )
            self.runners[spec.name] = NodeRunner(
                spec.name,
                node,
                group,
                outlets,
                paced=paced,
                prime_with=self._settled if paced else None,
                on_exit=self._on_runner_exit,
            )

    def _realtime_only(self, node: str, port: str) -> bool:
        """Whether every consumer in another process takes this output newest-only (realtime
        or keep_last): then a saturated link drops its samples instead of holding the producer
        back."""
        modes = [
            self.graph.nodes[c].inputs[p].mode
            for c, p in self.graph.consumers(node, port)
            if c in self.remote
        ]
        return bool(modes) and all(m != "lossless" for m in modes)  # realtime or keep_last

    def _may_go_down(self, node: str, port: str) -> bool:
        """Whether an output has a lossless consumer on another machine that may be out of
        reach for a while (`outage_s`): then what it sends meanwhile waits in a backlog."""
        return any(
            self.graph.nodes[c].inputs[p].mode == "lossless"
            and self.graph.nodes[c].inputs[p].outage_s > 0
            and self.graph.nodes[c].machine != self.opts.machine
            for c, p in self.graph.consumers(node, port)
        )

    def _outage_limit(self, node: str) -> tuple[float, str]:
        """How long `node`'s machine may be out of reach, and the link that says so: the least
        `outage_s` of the links between this process and that machine (else the graph's)."""
        machine = self.graph.nodes[node].machine
        if machine == self.opts.machine:
            return 0.0, ""  # a process of this machine: gone is gone
        there = {n for n, spec in self.graph.nodes.items() if spec.machine == machine}
        links = [
            (i.outage_s, f"{i.source_node}/{i.source_port} -> {n}.{p}")
            for n, spec in self.graph.nodes.items()
            for p, i in spec.inputs.items()
            if {i.source_node, n} & there and {i.source_node, n} & set(self.runners)
        ]
        return min(links, default=(self.graph.outage_s, f"to machine {machine!r}"))

    def _declare_presence(self) -> None:
        lv = self.data.liveliness()
        self._tokens = [
            lv.declare_token(keys.token(self.opts.run_id, "node", n)) for n in self.runners
        ]
        # `@` chunks are verbatim in Zenoh: each kind of token needs its own subscriber
        self._liveliness_subs = [
            lv.declare_subscriber(
                keys.token(self.opts.run_id, what),
                zenoh.handlers.Callback(self._on_liveliness, indirect=False),
                history=True,
            )
            for what in ("node", "done")
        ]

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        what, node = parts[-2], parts[-1]
        with self._changed:
            if sample.kind == zenoh.SampleKind.PUT:
                (self._alive if what == "@node" else self._done).add(node)
                if what == "@node" and node in self._outages:
                    gone = time.monotonic() - self._outages.pop(node)
                    log.warning("node %r is back after %.1f s: the link resumed", node, gone)
            elif what == "@node" and node in self._alive:
                self._alive.discard(node)
                self._gone(node)
            self._changed.notify_all()

    def _gone(self, node: str) -> None:
        """A node's token went away (call with `_changed` held): it finished, it failed, or
        the link to its machine is down (then it has `outage_s` to come back)."""
        if node not in self.remote:
            return
        if node not in self._done and self._outage_limit(node)[0]:
            log.warning("node %r is out of reach: waiting for the link to resume", node)
            self._outages[node] = time.monotonic()
            return
        if node not in self._done:  # each one, even mid-stop
            spec = self.graph.nodes.get(node)
            where = f" on machine {spec.machine!r}" if spec and spec.machine else ""
            self._fail(f"node {node!r}{where} vanished before it finished")
        self._force_eos_from(node)  # finished or not, nothing more will come from it

    def _check_outages(self) -> None:
        """Fail the run once per machine out of reach longer than one of its links allows
        (call with `_changed` held): inputs from it end, outputs waiting for it give up."""
        now = time.monotonic()
        for node, since in list(self._outages.items()):
            limit, link = self._outage_limit(node)
            if node not in self._outages or now - since <= limit:
                continue
            machine = self.graph.nodes[node].machine
            self._fail(
                f"link {link}: machine {machine!r} out of reach for {now - since:.1f} s, "
                f"longer than its outage_s of {limit:g} s"
            )
            for gone in [n for n in self._outages if self.graph.nodes[n].machine == machine]:
                del self._outages[gone]
                self._force_eos_from(gone)
                self._give_up_links_to(gone)

    def _give_up_links_to(self, node: str) -> None:
        for r in self.runners.values():
            for port, outlet in r.outlets.items():
                if outlet.backlog and node in (c for c, _ in self.graph.consumers(r.name, port)):
                    outlet.backlog.close()

    def _fail(self, message: str) -> None:
        self.failures.append({"time": time.time(), "message": message})
        log.error(message)

    def _force_eos_from(self, node: str) -> None:
        """Inputs fed by a vanished node will never see its end of stream: end them here,
        after what their screens hold (`Inlet.end_forced`)."""
        for r in self.runners.values():
            for inlet in r.inlets.inlets.values():
                if inlet.key.startswith(keys.node_prefix(self.opts.run_id, node)):
                    inlet.end_forced()
            r.inlets.poke()

    def _spawn_children(self) -> None:
        graph_file = self.opts.out_dir / "graph.yaml"
        for group in self.child_groups:
            cmd = [
                sys.executable,
                "-m",
                "rvdslam.runtime.cli",
                "run",
                str(graph_file),
                "--process",
                group,
                "--out",
                str(self.opts.out_dir),
                "--run-id",
                self.opts.run_id,
                "--quiet",
                *(["--graph-dir", str(self._graph_dir())] if self._graph_dir() else []),
                *sum((["--connect", e] for e in self.opts.listen), []),
                *sum((["--control-connect", e] for e in self.opts.control_listen), []),
            ]
            if self.opts.machine:
                cmd += ["--machine", self.opts.machine]
            if self.opts.certs:
                cmd += ["--certs", str(self.opts.certs)]
            if self.opts.hosts:
                cmd += ["--hosts", str(self.opts.hosts.resolve())]
            self._children[group] = subprocess.Popen(cmd)

    def _wait_for_remote(self) -> bool:
        """Wait until every node of other processes/machines is declared and matched."""
        if not self.remote:
            return True
        t0 = time.monotonic()
        last_note = t0
        with self._changed:
            while True:
                missing = [n for n in self.remote if n not in self._alive and n not in self._done]
                if not missing:
                    break
                if self.interrupted or self.failures:
                    return False
                now = time.monotonic()
                if self.opts.wait_s is not None and now - t0 > self.opts.wait_s:
                    self._fail(f"timed out waiting for nodes: {', '.join(missing)}")
                    return False
                if any(p.poll() not in (None, 0) for p in self._children.values()):
                    self._fail("a node process exited during start-up")
                    return False
                if now - last_note > 5 and not self.opts.quiet:
                    where = sorted({self.graph.nodes[n].machine or "this host" for n in missing})
                    log.warning(
                        "waiting for nodes %s (on %s)", ", ".join(missing), ", ".join(where)
                    )
                    last_note = now
                self._changed.wait(0.2)
        if not self._check_peers():
            return False
        # a consumer's declaration travels with its token; still confirm each link is matched
        deadline = time.monotonic() + 5.0
        for name, r in self.runners.items():
            for port, outlet in r.outlets.items():
                wanted = [c for c, _ in self.graph.consumers(name, port) if c in self.remote]
                while wanted and not outlet.matched() and time.monotonic() < deadline:
                    time.sleep(0.01)
                if wanted and not outlet.matched():
                    self._fail(
                        f"{name}/{port} is not reaching {', '.join(wanted)}: check the "
                        "endpoints (--listen/--connect, machines:)"
                    )
                    return False
        return True

    def _check_peers(self) -> bool:
        """Learn each remote node's session; refuse a machine that runs a different graph."""
        for peer in self._ask_peers():
            for node in peer.get("nodes") or []:
                if node in self.remote:
                    self.producers[node] = str(peer.get("zid"))
                    if isinstance(peer.get("pid"), int):
                        self.producer_pids[node] = peer["pid"]
            if (
                self.opts.process is None
                and peer.get("process") is None
                and peer.get("machine") != self.opts.machine
                and peer.get("fingerprint") != self._fingerprint
            ):
                diff = differences(self._resolved, peer.get("resolved") or {})
                self.build_error = (
                    f"machine {peer.get('machine')!r} runs a different graph (fingerprint "
                    f"{peer.get('fingerprint')} there, {self._fingerprint} here): "
                    + ("; ".join(diff) or "see its graph.yaml")
                    + "; start every machine with the same graph and --set values"
                )
                self._fail(self.build_error)
                return False
        return self._expect_producers()

    def _ask_peers(self, patience_s: float = 15.0) -> list[dict[str, Any]]:
        """Every process's `run_info`, asked again until each remote node's has answered (a
        process group's control link to another machine may come up after its data link)."""
        deadline = time.monotonic() + patience_s
        while True:
            peers = []
            for reply in self.ctl.get(keys.run_info(self.opts.run_id), timeout=5.0):
                if reply.ok is not None:
                    with contextlib.suppress(ValueError):
                        peers.append(json.loads(reply.ok.payload.to_string()))
            heard = {n for p in peers for n in p.get("nodes") or []}
            if set(self.remote) <= heard or time.monotonic() > deadline:
                return peers
            time.sleep(0.2)

    def _expect_producers(self) -> bool:
        """Tell each input fed from another process which session its producer is."""
        for r in self.runners.values():
            for inlet in r.inlets.inlets.values():
                if inlet.screen.producer is not None or inlet.key == TELEMETRY:
                    continue
                node = keys.parse(inlet.key)[1]
                if node in self.remote and node not in self.producers:
                    self._fail(f"node {node!r} is up but its process did not say who it is")
                    return False
                if node in self.remote:
                    inlet.producer_pid = self.producer_pids.get(node)
                    inlet.screen.expect(self.producers[node])
        return True

    # --- priming ------------------------------------------------------------------------
    def _settled(self) -> int | None:
        """Messages the nodes of this machine's processes have handled in all, None while one
        holds one: a paced source's clock starts once this is stable (`NodeRunner`). A source
        in a `process:` group of its own would otherwise start its clock at once, and a slow
        first call downstream (kernels loaded, first allocations) cost the messages behind
        it. The others are asked over the control session; a frame in flight between two
        processes is in no count, so with others the total must include the first frame."""
        total = settled(self.runners.values())
        if total is None or not self.siblings:
            return total
        heard: dict[str, int | None] = {}
        for reply in self.ctl.get(keys.settled(self.opts.run_id), timeout=2.0):
            if reply.ok is not None:
                with contextlib.suppress(ValueError):  # not a count: as if unheard
                    heard[str(reply.ok.key_expr)] = settled_count(reply.ok.payload.to_string())
        wanted = [keys.settled(self.opts.run_id, p) for p in self.siblings]
        parts = [heard.get(k) for k in wanted]
        if None in parts:
            return None
        total += sum(n for n in parts if n is not None)
        return total or None

    def _answer_settled(self, query: zenoh.Query) -> None:
        # on this process's own key: replies on one key are consolidated to the latest
        key = keys.settled(self.opts.run_id, self._process_label())
        query.reply(key, json.dumps(settled(self.runners.values())))

    # --- running ------------------------------------------------------------------------
    def _on_runner_exit(self, runner: NodeRunner) -> None:
        with self._changed:
            if runner.state == State.ERROR:
                self._fail(f"node {runner.name!r} failed:\n{runner.error}")
            self._done.add(runner.name)
            self._changed.notify_all()
        with contextlib.suppress(zenoh.ZError):
            self._done_tokens.append(
                self.data.liveliness().declare_token(
                    keys.token(self.opts.run_id, "done", runner.name)
                )
            )

    def request_stop(self, reason: str | None = None) -> None:
        """Graceful stop: sources end their streams; everything downstream drains."""
        with self._changed:
            if reason == "interrupt":
                self.interrupted = True
            if self._stopping_since is None:
                self._stopping_since = time.monotonic()
                for r in self.runners.values():
                    if isinstance(r.node, Source):
                        r.command("stop")
            self._changed.notify_all()

    def abort(self) -> None:
        """Hard stop: every node leaves now (still flushing its writers)."""
        for r in self.runners.values():
            r.abort_requested = True
            r.command("stop")
            r.inlets.close()
            for outlet in r.outlets.values():
                if outlet.backlog is not None:
                    outlet.backlog.close()

    def _linger(self) -> None:
        """Keep the links open until every other process's nodes are done (or gone): over a
        slow link our last messages and end of stream may still be on their way, and closing
        now would cut them off and make us look vanished."""
        deadline = time.monotonic() + self.opts.drain_s
        with self._changed:
            while (time.monotonic() < deadline or self._outages) and not self.interrupted:
                self._check_outages()
                if not self._outages and all(
                    n in self._done or n not in self._alive for n in self.remote
                ):
                    return
                self._changed.wait(0.1)

    def _sample_memory(self) -> None:
        rss = psutil.Process().memory_info().rss / 2**20
        self._rss_peak = max(self._rss_peak, rss)

    def _supervise(self) -> None:
        progress = RunProgress(self.runners, enabled=not self.opts.quiet)
        try:
            self._supervise_loop(progress)
        finally:
            progress.close()

    def _supervise_loop(self, progress: RunProgress) -> None:
        aborted = False
        while True:
            self._sample_memory()
            progress.update()
            with self._changed:
                running = [r for r in self.runners.values() if r.thread.is_alive()]
                children = [p for p in self._children.values() if p.poll() is None]
                if not running and not children:
                    return
                if self.failures and self._stopping_since is None:
                    self._changed.release()
                    try:
                        self.request_stop("failure")
                    finally:
                        self._changed.acquire()
                self._check_outages()
                stopping = self._stopping_since
                self._changed.wait(0.1)
            if (
                stopping is not None
                and not aborted
                and time.monotonic() - stopping > self.opts.drain_s
            ):
                log.warning("graph did not drain within %.0f s: aborting", self.opts.drain_s)
                self.abort()
                for p in children:
                    p.terminate()
                aborted = True
            if stopping is not None and time.monotonic() - stopping > self.opts.drain_s + 10:
                for p in children:
                    p.kill()
                return

    def run(self) -> int:
        self.opts.out_dir.mkdir(parents=True, exist_ok=True)
        self._done_tokens: list[Any] = []
        self._open_sessions()
        stop_handlers = self._install_signals()
        server = telem = None
        try:
            try:
                self._build()
            except NodeBuildError as exc:
                self.build_error = str(exc)
                self._fail(self.build_error)
                return EXIT_USAGE
            server = control.ControlServer(  # before presence: peers ask it once they see us
                self.ctl, self.opts.run_id, self.runners, self.info, self._process_label()
            )
            self._settled_q = self.ctl.declare_queryable(  # before presence, as the server
                keys.settled(self.opts.run_id, self._process_label()),
                zenoh.handlers.Callback(self._answer_settled, indirect=False),
            )
            self._declare_presence()
            telem = telemetry.Publisher(self.ctl, self.opts.run_id, self.runners)
            try:
                active.register(self.info())
            except active.StateDirError as exc:  # the run goes on; only local tools miss it
                log.warning("not listed for rvdslam ctl/status: %s", exc)
            self._spawn_children()
            self._rss_start = psutil.Process().memory_info().rss / 2**20
            if self._wait_for_remote():
                for r in sorted(self.runners.values(), key=lambda r: isinstance(r.node, Source)):
                    r.start()
                    r.command("start")
            else:
                self.abort()
                for r in self.runners.values():
                    r.start()
            self._supervise()
            self._linger()
        finally:
            self._restore_signals(stop_handlers)
            for r in self.runners.values():
                if r.thread.ident is not None:
                    r.thread.join(timeout=2.0)
            code = self._exit_code()
            for feed in self._feeds:
                feed.close()
            if telem:
                telem.close()
            self._write_summary(code)
            if server:
                server.close()
            active.unregister()
            self.ctl.close()
            self.data.close()
        return code

    def _exit_code(self) -> int:
        if self.build_error:
            return EXIT_USAGE
        codes = [p.returncode for p in self._children.values()]
        self.interrupted = self.interrupted or EXIT_INTERRUPTED in codes
        child_failed = any(c not in (EXIT_OK, EXIT_INTERRUPTED, None) for c in codes)
        if self.failures or child_failed:
            return EXIT_FAILED
        return EXIT_INTERRUPTED if self.interrupted else EXIT_OK

    # --- signals ------------------------------------------------------------------------
    def _install_signals(self) -> dict[int, Any]:
        if threading.current_thread() is not threading.main_thread():
            return {}
        previous: dict[int, Any] = {}
        count = {"n": 0}

        def handler(signum: int, frame: Any) -> None:
            count["n"] += 1
            if count["n"] == 1:
                if not self.opts.quiet:
                    log.warning("stopping: sources end, the graph drains (again to abort)")
                self.request_stop("interrupt")
                for p in self._children.values():
                    if p.poll() is None:
                        p.send_signal(signal.SIGTERM)
            else:
                self.abort()

        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, handler)
        return previous

    def _restore_signals(self, previous: dict[int, Any]) -> None:
        for sig, h in previous.items():
            signal.signal(sig, h)

    # --- summary ------------------------------------------------------------------------
    def _node_entries(self) -> dict[str, Any]:
        """Each local node's status, placement, traceback and own summary."""
        nodes: dict[str, Any] = {}
        for name, r in self.runners.items():
            entry = r.status()
            entry["type"] = self.graph.nodes[name].type
            entry["process"] = self.opts.process
            entry["machine"] = self.graph.nodes[name].machine
            if r.error:
                entry["traceback"] = r.error
            kept = {p: o.backlog.stats() for p, o in r.outlets.items() if o.backlog is not None}
            if kept:
                entry["backlog"] = kept  # outputs that waited for a link that was down
            try:
                entry["summary"] = r.node.summary()
            except Exception as exc:
                entry["summary"] = {"error": f"summary() failed: {exc}"}
            nodes[name] = entry
        return nodes

    def _merge_process_parts(self, nodes: dict[str, Any], processes: dict[str, Any]) -> None:
        """Fold in what each process group left in `processes/<group>.json`."""
        for group in self.child_groups:
            part = self.opts.out_dir / "processes" / f"{group}.json"
            if part.exists():
                data = json.loads(part.read_text())
                nodes.update(data["nodes"])
                self.failures.extend(data.get("failures", []))
                processes[group] = data.get("memory", {})
            else:
                self._fail(f"process {group!r} left no summary (it was killed?)")

    def _write_summary(self, code: int) -> None:
        """summary.json of the run (a process group writes its part for the main process)."""
        nodes = self._node_entries()
        out = self.opts.out_dir
        memory = {
            "rss_start_mb": round(self._rss_start, 1),
            "rss_peak_mb": round(self._rss_peak, 1),
        }
        if self.opts.process is not None:
            part = {"nodes": nodes, "failures": self.failures, "memory": memory}
            write_text_atomic(
                out / "processes" / f"{self.opts.process}.json", json.dumps(part, default=str)
            )
            return
        processes = {"main": memory}
        self._merge_process_parts(nodes, processes)
        if code in (EXIT_FAILED, EXIT_USAGE):
            status = "failed"
        else:
            status = "interrupted" if self.interrupted else "completed"
        metrics = {
            n: e["summary"]["metrics"]
            for n, e in nodes.items()
            if isinstance(e.get("summary"), dict) and "metrics" in e["summary"]
        }
        summary = {
            "graph": self.graph.name,
            "mode": self.graph.mode,
            "machine": self.opts.machine,
            "status": status,
            "exit_code": code,
            "started": self._started_at,
            "duration_s": round(time.time() - self._started_at, 3),
            "failures": self.failures,
            "processes": processes,
            "nodes": nodes,
            "metrics": metrics,
        }
        write_text_atomic(out / "summary.json", json.dumps(summary, indent=2, default=str))
