"""The Zenoh key scheme of a run: every key expression the runtime and its tools use.

    rvdslam/<run>/<node>/<port>       data, one publication per output port
    rvdslam/<run>/<node>/@ctl         lifecycle commands (a queryable per node)
    rvdslam/<run>/<node>/@status      telemetry, JSON about once a second
    rvdslam/<run>/@node/<node>        liveliness: the node is up
    rvdslam/<run>/@done/<node>        liveliness: the node has finished
    rvdslam/<run>/@run/<process>      queryable: run, graph, machine, data session id, nodes,
                                      fingerprint of the resolved graph

Every key carries the run id, so two runs on one host (or one network) never hear each
other. Zenoh matches `@` chunks only verbatim, so `rvdslam/<run>/*/@ctl` never reaches a
status key and `*` never matches a liveliness chunk.
"""

from __future__ import annotations

import re
import secrets

ROOT = "rvdslam"
SAFE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
WILDCARDS = set("*$?#/")


class NameRefused(ValueError):
    """A run id or node name that would not address exactly one thing."""


def check_name(what: str, value: str) -> str:
    """A run id or node name as one literal key chunk; wildcards and separators refused."""
    if WILDCARDS & set(value):
        raise NameRefused(
            f"{what} {value!r}: wildcards and '/' are refused; name exactly one {what}"
        )
    if not SAFE.match(value):
        raise NameRefused(
            f"{what} {value!r}: use letters, digits, '_', '.', '-' (at most 64, not starting "
            "with '.' or '-')"
        )
    return value


def new_run_id(graph: str) -> str:
    """A fresh run id for a run on one host: the graph's name plus 6 random hex digits."""
    return f"{graph}-{secrets.token_hex(3)}"


def data(run: str, node: str, port: str) -> str:
    return f"{ROOT}/{run}/{node}/{port}"


def node_prefix(run: str, node: str) -> str:
    """What every data key of `node` starts with."""
    return f"{ROOT}/{run}/{node}/"


def ctl(run: str, node: str) -> str:
    return f"{ROOT}/{run}/{node}/@ctl"


def status(run: str, node: str = "*") -> str:
    return f"{ROOT}/{run}/{node}/@status"


def token(run: str, what: str, node: str = "*") -> str:
    """Liveliness token of a node: `what` is "node" (up) or "done" (finished)."""
    return f"{ROOT}/{run}/@{what}/{node}"


def run_info(run: str, process: str = "*") -> str:
    return f"{ROOT}/{run}/@run/{process}"


def settled(run: str, process: str = "*") -> str:
    """Where a process answers how many messages its nodes have handled (a source's priming)."""
    return f"{ROOT}/{run}/@settled/{process}"


def parse(key: str) -> tuple[str, str, str]:
    """(run, node, port or @kind) of a data, ctl or status key."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != ROOT:
        raise NameRefused(f"not an rvdslam key: {key!r}")
    return parts[1], parts[2], parts[3]
