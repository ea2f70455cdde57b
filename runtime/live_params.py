"""Live params: `rvdslam param get|set NODE.PARAM [VALUE]` on a running node.

A node class names the params that may change while it runs (`live_params`); anything else is
refused, naming the ones that are live. A new value is parsed like `--set` (a YAML scalar),
validated by the node's own params model exactly as the graph is, and applied by the node's
thread between two messages (`NodeRunner.call_between`), so a message never sees half a change.
The request travels on the node's control queryable as `param {json}`.
"""

from __future__ import annotations

import json
from typing import Any

import yaml
from pydantic import ValidationError

from rvdslam.runtime.node import Node

PREFIX = "param "
APPLY_WAIT_S = 2.0


class ParamError(ValueError):
    """A param request that cannot be applied; the message says why and what would be valid."""


def request(op: str, param: str, value: str | None = None) -> str:
    """The control payload of a get or set."""
    return PREFIX + json.dumps({"op": op, "param": param, "value": value})


def parse_value(text: str) -> Any:
    """A command-line value as `--set` reads it: YAML scalars (3, 0.5, true, null, text)."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def validated(node: Node, param: str, raw: str) -> Any:
    """The params model `node` would have with `param` set to `raw`; ParamError otherwise."""
    params = node.params
    fields = type(params).model_fields
    live = tuple(getattr(node, "live_params", ()))
    if param not in fields:
        raise ParamError(
            f"{type(node).__name__} has no param {param!r}; its params: {', '.join(fields)}"
        )
    if param not in live:
        raise ParamError(
            f"{param!r} is not live: it is read once, when the node is built; "
            + (
                f"live params of {type(node).__name__}: {', '.join(live)}"
                if live
                else "this node has no live params"
            )
        )
    try:
        return type(params).model_validate({**params.model_dump(), param: parse_value(raw)})
    except ValidationError as exc:
        problems = "; ".join(e["msg"] for e in exc.errors())
        raise ParamError(f"{param}={raw!r}: {problems}") from None


def answer(name: str, runner: Any, payload: str) -> dict[str, Any]:
    """Serve one `param {...}` control request for the node `runner` runs."""
    try:
        req = json.loads(payload[len(PREFIX) :])
        op, param = req["op"], str(req["param"])
    except (ValueError, KeyError, TypeError):
        return {"ok": False, "node": name, "error": f"malformed param request {payload!r}"}
    node = runner.node
    live = list(getattr(node, "live_params", ()))
    try:
        if op == "get":
            if param not in type(node.params).model_fields:
                raise ParamError(f"{type(node).__name__} has no param {param!r}")
            value = node.params.model_dump(mode="json")[param]
            return {"ok": True, "node": name, "param": param, "value": value, "live": live}
        if op != "set":
            raise ParamError(f"unknown param operation {op!r}: use get or set")
        new = validated(node, param, str(req.get("value")))
        old = node.params.model_dump(mode="json")[param]
        runner.call_between(lambda: setattr(node, "params", new))
        applied = runner.wait_applied(APPLY_WAIT_S)
        return {
            "ok": applied,
            "node": name,
            "param": param,
            "old": old,
            "value": new.model_dump(mode="json")[param],
            "applied": applied,
            **({} if applied else {"error": "not applied yet: the node is busy with a message"}),
        }
    except ParamError as exc:
        return {"ok": False, "node": name, "param": param, "error": str(exc), "live": live}
