"""A node's life in the runtime: its thread, its state machine and its counters.

States: idle -> running <-> paused -> stopped, or error. Commands (start, pause, resume,
reset) arrive from the control plane on another thread; the node's own thread applies them
between messages, so node code never needs a lock.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
import traceback
from array import array
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from rvdslam.runtime import threadclock
from rvdslam.runtime.bus import InletGroup, Outlet
from rvdslam.runtime.memory import release_freed_memory
from rvdslam.runtime.node import Emitted, Node, Source, iter_emitted


class State(StrEnum):
    IDLE = "idle"
    RUNNING = "running"
    PAUSED = "paused"
    STOPPED = "stopped"
    ERROR = "error"


COMMANDS = ("start", "pause", "resume", "reset", "stop")
PRIME_TIMEOUT_S = 120.0  # a first frame still in the graph after this starts the clock anyway
log = logging.getLogger("rvdslam.runtime")


@dataclass
class Counters:
    """What telemetry and summary.json report for a node."""

    inputs: dict[str, int] = field(default_factory=dict)
    outputs: dict[str, int] = field(default_factory=dict)
    processed: int = 0
    busy_s: float = 0.0
    # CPU time of the node's thread in `process` (busy_s minus waiting for a core or the GIL;
    # native worker threads a library starts are not in it)
    cpu_s: float = 0.0
    # of busy_s, how long the thread sat runnable waiting for a core (Linux; busy_s - cpu_s
    # - core_wait_s is time blocked: in CPython mostly waiting for the GIL)
    core_wait_s: float = 0.0
    waited_s: float = 0.0  # messages' time between their producer's send and this node's take
    latency_s: float | None = None  # last message: now - capture time at the source
    latency_max_s: float = 0.0
    latencies_s: array = field(default_factory=lambda: array("d"))  # every message's, 8 B each
    started: float | None = None
    ended: float | None = None
    first_at: float | None = None  # wall time the first message was handled
    last_at: float | None = None  # ... and the last one
    resets: int = 0
    primed_s: float | None = None  # a paced source: how long its first message took to settle
    behind_max_s: float = 0.0  # a paced source: the most it emitted after its clock's time

    def rate_hz(self) -> float:
        if self.started is None or self.processed == 0:
            return 0.0
        span = (self.ended or time.time()) - self.started
        return self.processed / span if span > 0 else 0.0


def latency_percentiles_ms(latencies_s: array) -> dict[str, float | None]:
    """p50 and p99 of capture-to-output latency over the whole run (None before the first)."""
    if not latencies_s:
        return {"latency_p50_ms": None, "latency_p99_ms": None}
    snapshot = latencies_s[:]  # a copy: the node's thread may append while this runs
    p50, p99 = np.percentile(np.frombuffer(snapshot, dtype=np.float64), [50, 99]) * 1000
    return {"latency_p50_ms": round(float(p50), 2), "latency_p99_ms": round(float(p99), 2)}


def settled(runners: Iterable[NodeRunner]) -> int | None:
    """How many messages the running processors and sinks have handled in all, or None while
    one still holds one (queued or in `process`). Local delivery is synchronous, so what a
    node emits is queued downstream before it counts its own message as handled; two equal
    totals a moment apart mean the graph of this process is idle."""
    total = 0
    for r in runners:
        if isinstance(r.node, Source) or r.state in (State.STOPPED, State.ERROR):
            continue
        inlets = r.inlets.inlets.values()
        taken = sum(i.stats.received for i in inlets)
        if taken != r.counters.processed or any(i.depth for i in inlets if i.ends_stream):
            return None
        total += sum(i.stats.received for i in inlets if i.ends_stream)  # not telemetry's
    return total


class NodeRunner:
    """Runs one node in its own thread, wired to its inlets and outlets."""

    def __init__(
        self,
        name: str,
        node: Node,
        inlets: InletGroup,
        outlets: dict[str, Outlet],
        *,
        paced: bool = False,
        prime_with: Callable[[], int | None] | None = None,
        on_exit: Callable[[NodeRunner], None] = lambda r: None,
    ) -> None:
        self.name, self.node, self.inlets, self.outlets = name, node, inlets, outlets
        self.paced = paced
        # a paced source's clock starts once this says its first message is handled (a total
        # of messages handled, stable twice; None while some node still holds one: `settled`)
        self.prime_with = prime_with
        self.state = State.IDLE
        self.error: str | None = None
        self.counters = Counters(
            inputs={p: 0 for p in inlets.inlets}, outputs={p: 0 for p in outlets}
        )
        self._on_exit = on_exit
        self._lock = threading.Condition()
        self._pending: list[str] = []
        self._calls: list[Callable[[], None]] = []  # run by the node's thread between messages
        self._started = threading.Event()
        self._paused = False
        self.stop_requested = False  # graceful: a source ends its stream, others drain
        self.abort_requested = False  # hard: leave now, flush what is there
        self._capture: float | None = None
        self._finishing = False
        self.thread = threading.Thread(target=self._main, name=f"node:{name}", daemon=True)

    # --- control (any thread) -----------------------------------------------------------
    def command(self, cmd: str) -> str:
        """Apply a lifecycle command; returns the state after it (or the queued intent)."""
        if cmd not in COMMANDS:
            raise ValueError(f"unknown command {cmd!r}; use one of {', '.join(COMMANDS)}")
        with self._lock:
            if self.state in (State.STOPPED, State.ERROR) and cmd != "stop":
                return self.state.value
            if cmd == "start":
                self._started.set()
            elif cmd == "pause":
                self._paused = True
                if self.state == State.RUNNING:
                    self.state = State.PAUSED
            elif cmd == "resume":
                self._paused = False
                if self.state == State.PAUSED:
                    self.state = State.RUNNING
            elif cmd == "reset":
                self._pending.append("reset")
            elif cmd == "stop":
                self.stop_requested = True
                self._started.set()
            self._lock.notify_all()
            state = self.state.value
        self.inlets.poke()  # a node waiting for a message sees the command now
        return state

    def call_between(self, fn: Callable[[], None]) -> None:
        """Have the node's thread run `fn` between two messages (a live param change)."""
        with self._lock:
            self._calls.append(fn)
            self._lock.notify_all()
        self.inlets.poke()

    def wait_applied(self, timeout: float) -> bool:
        """Wait until queued commands (reset, calls) have been applied by the node's thread."""
        deadline = time.monotonic() + timeout
        with self._lock:
            while (self._pending or self._calls) and time.monotonic() < deadline:
                self._lock.wait(0.02)
            return not (self._pending or self._calls)

    def start(self) -> None:
        self.thread.start()

    # --- the node's thread ----------------------------------------------------------------
    def _main(self) -> None:
        self._started.wait()
        with self._lock:
            if self.state == State.IDLE:
                self.state = State.PAUSED if self._paused else State.RUNNING
        self.counters.started = time.time()
        try:
            if isinstance(self.node, Source):
                self._run_source(self.node)
            else:
                self._run_processor()
            self._capture = None
            self._finishing = True
            last = self.node.finish()  # writers flush here, also on abort
            if not self.abort_requested:
                self._emit(last)
            self._set(State.STOPPED)
        except Exception:
            self.error = traceback.format_exc()
            self._set(State.ERROR)
            self._finish_after_error()
        finally:
            self.counters.ended = time.time()
            self.inlets.close()  # a stopped node must never hold its producers back
            self._send_eos()
            try:
                self.node.close()
            except Exception:
                self.error = self.error or traceback.format_exc()
            release_freed_memory()  # what the node dropped is not held to the run's end
            threadclock.close()
            self._on_exit(self)

    def _finish_after_error(self) -> None:
        """After a crash in `process`, still give writers the chance to flush what they have."""
        if self._finishing:  # it was `finish` itself that failed: do not run it twice
            return
        with contextlib.suppress(Exception):
            self.node.finish()

    def _set(self, state: State) -> None:
        with self._lock:
            self.state = state
            self._lock.notify_all()

    def _between_messages(self) -> bool:
        """Apply commands and honour pause; False when the node should stop."""
        with self._lock:
            while True:
                if self._pending:
                    self._pending.clear()
                    self.node.reset()
                    self.counters.resets += 1
                    self._lock.notify_all()
                while self._calls:
                    self._calls.pop(0)()
                    self._lock.notify_all()
                if self.abort_requested:
                    return False
                if not self._paused or self.stop_requested:
                    return True
                self._lock.wait(0.05)

    def _run_source(self, node: Source) -> None:
        """Emit what the source generates; paced, by stamps from the first message on.

        A paced source with `prime_with` primes the graph: its first message goes out without
        a capture time (its latency is the graph's warm-up, not the pipeline's: compiled code
        loaded from a cache, first allocations, a first model or file written) and the clock
        starts at the second, once every node of this process has handled the first. Measured
        on a 61-frame recording replayed at 15 Hz: the busiest node's first call took 2.9 s and
        45 of its 60 frames were dropped behind it; 12 to 19 after this, all spread over the run.
        """
        t0: float | None = None
        stamp0, step0 = 0.0, 0
        rate = float(getattr(node, "rate_hz", 0) or 0)
        priming = self.paced and self.prime_with is not None
        for step, emitted in enumerate(node.generate()):
            if not self._between_messages() or self.stop_requested:
                break
            pairs = list(iter_emitted(emitted))
            if self.paced and pairs:
                stamp = pairs[0][1].stamp
                if t0 is None:
                    t0, stamp0, step0 = time.monotonic(), stamp, step
                # recorded stamps set the pace; sources without stamps fall back to rate_hz
                offset = stamp - stamp0 if stamp > stamp0 or not rate else (step - step0) / rate
                delay = t0 + offset - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                # a source slower than its clock loses no frame: the stream just runs late
                self.counters.behind_max_s = max(self.counters.behind_max_s, -delay)
            self._capture = None if priming and pairs else time.time()
            self._emit(pairs)
            self._count()
            if priming and pairs:
                self._wait_primed()
                priming, t0 = False, None  # the clock starts with the next message

    def _wait_primed(self) -> None:
        """Wait until every other node of this process has handled all it was sent."""
        assert self.prime_with is not None
        t0 = time.monotonic()
        last: int | None = None
        while not (self.stop_requested or self.abort_requested):
            done = self.prime_with()
            if done is not None and done == last:  # twice, with nothing handled in between
                break
            last = done
            if time.monotonic() - t0 > PRIME_TIMEOUT_S:
                log.warning(
                    "%s: the graph is still busy with the first message after %.0f s; "
                    "starting the clock anyway",
                    self.name,
                    PRIME_TIMEOUT_S,
                )
                break
            time.sleep(0.02)
        self.counters.primed_s = round(time.monotonic() - t0, 3)

    def _run_processor(self) -> None:
        # `ctl NODE stop` ends a processor too: it finishes, and its closed inputs no longer
        # hold its producers back
        while self._between_messages() and not self.stop_requested:
            item = self.inlets.next(timeout=0.1)
            if item is None:
                if self.inlets.all_drained or self.abort_requested:
                    return
                continue
            port, delivery = item
            self.counters.inputs[port] += 1
            self._capture = delivery.meta.get("cap")
            sent = delivery.meta.get("sent")
            if isinstance(sent, float):
                self.counters.waited_s += max(0.0, time.time() - sent)
            t, cpu, queued = time.perf_counter(), time.thread_time(), threadclock.core_wait_s()
            emitted = self.node.process(port, delivery.msg)
            self.counters.busy_s += time.perf_counter() - t  # compute only, not waiting to emit
            self.counters.cpu_s += time.thread_time() - cpu
            self.counters.core_wait_s += threadclock.core_wait_s() - queued
            self._emit(emitted)
            self._count()
            if self._capture is not None:
                lat = time.time() - self._capture
                self.counters.latency_s = lat
                self.counters.latency_max_s = max(self.counters.latency_max_s, lat)
                self.counters.latencies_s.append(lat)

    def _count(self) -> None:
        c = self.counters
        c.processed += 1
        c.last_at = time.time()
        c.first_at = c.first_at or c.last_at

    def _emit(self, emitted: Emitted) -> None:
        for port, msg in iter_emitted(emitted):
            outlet = self.outlets.get(port)
            if outlet is None:
                raise KeyError(f"node {self.name!r} emitted on undeclared output {port!r}")
            outlet.send(msg, self._capture)
            self.counters.outputs[port] += 1

    def _send_eos(self) -> None:
        for outlet in self.outlets.values():
            with contextlib.suppress(Exception):
                outlet.send_eos()

    # --- telemetry ------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        c = self.counters
        links = {
            port: {
                "from": inlet.key,
                "received": inlet.stats.received,
                # overwritten in the queue, or lost on a saturated realtime link
                "dropped": inlet.stats.dropped + inlet.lost,
                "lost": inlet.lost,
                "emitted": inlet.stats.emitted,
                "queue": inlet.depth,
                "capacity": inlet.capacity,
                "mode": inlet.mode,
                "rejected": dict(inlet.screen.rejected),
                **(
                    {"shm_in_place": inlet.reader.in_place, "shm_copied": inlet.reader.copied}
                    if inlet.reader is not None
                    else {}
                ),
                # messages that came on its doorbell (`runtime.doorbell`), not over Zenoh
                **({"doorbell": inlet.bell.taken} if inlet.bell is not None else {}),
            }
            for port, inlet in self.inlets.inlets.items()
        }
        return {
            "node": self.name,
            "type": type(self.node).__name__,
            "state": self.state.value,
            "in": sum(c.inputs.values()),
            "out": sum(c.outputs.values()),
            "inputs": dict(c.inputs),
            "outputs": dict(c.outputs),
            "rate_hz": round(c.rate_hz(), 3),
            "queue": sum(i.depth for i in self.inlets.inlets.values()),
            "drops": sum(i.stats.dropped + i.lost for i in self.inlets.inlets.values()),
            "rejected": sum(i.screen.total for i in self.inlets.inlets.values()),
            "latency_ms": None if c.latency_s is None else round(c.latency_s * 1000, 2),
            "latency_max_ms": round(c.latency_max_s * 1000, 2),
            **latency_percentiles_ms(c.latencies_s),
            "busy_s": round(c.busy_s, 4),
            "cpu_s": round(c.cpu_s, 4),
            "core_wait_s": round(c.core_wait_s, 4),
            "waited_s": round(c.waited_s, 4),
            "first_at": c.first_at,
            "last_at": c.last_at,
            "resets": c.resets,
            **({"primed_s": c.primed_s} if c.primed_s is not None else {}),
            **({"behind_max_s": round(c.behind_max_s, 3)} if self.paced else {}),
            "links": links,
            # per output: messages that went in shared memory, loaned, inline (`runtime.shm`)
            "shm_out": {p: dict(o.slots.stats) for p, o in self.outlets.items() if o.slots},
            "error": self.error.strip().splitlines()[-1] if self.error else None,
        }
