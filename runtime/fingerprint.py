"""Fingerprint of a resolved graph, so the machines of one run agree on what they run.

Each machine hashes its resolved graph (every param explicit; `machines:` left out, since each
machine names its own key files there, and `plugins:`, the absolute folders where this machine
found the graph's plug-ins) with the wire version, and refuses to run against a
machine whose hash differs, naming the params that differ.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

from rvdslam.runtime.codec import WIRE_VERSION


def comparable(resolved: dict[str, Any]) -> dict[str, Any]:
    """What must be identical on every machine of a run."""
    out = {k: v for k, v in resolved.items() if k not in ("machines", "plugins")}
    out["wire_version"] = WIRE_VERSION
    return out


def fingerprint(resolved: dict[str, Any]) -> str:
    blob = json.dumps(comparable(resolved), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _flat(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: value}


def differences(ours: dict[str, Any], theirs: dict[str, Any]) -> list[str]:
    """`path: ours vs theirs` for every leaf that differs (`nodes.` dropped for brevity)."""
    a, b = _flat(comparable(ours)), _flat(comparable(theirs))
    out = []
    for path in sorted(set(a) | set(b)):
        if a.get(path, "<absent>") != b.get(path, "<absent>"):
            name = path.removeprefix("nodes.").replace(".params.", ".")
            out.append(
                f"{name}: {a.get(path, '<absent>')!r} here, {b.get(path, '<absent>')!r} there"
            )
    return out
