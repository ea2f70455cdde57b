"""Human-readable descriptions of node types, for `rvdslam nodes [NAME]`."""

from __future__ import annotations

from typing import Literal, get_args, get_origin

from pydantic.fields import FieldInfo

from rvdslam.runtime.node import Node
from rvdslam.runtime.registry import catalog, resolve


def bounds(f: FieldInfo) -> list[str]:
    """A param's limits as written in its Field, e.g. ['>= 0', '< 1']."""
    out = []
    for m in f.metadata:
        for attr, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
            v = getattr(m, attr, None)
            if v is not None:
                out.append(f"{sym} {v}")
    return out


def param_hint(cls: type[Node], key: str) -> str | None:
    """Default, limits and meaning of one param, for an error about its value."""
    f = cls.Params.model_fields.get(key)
    if f is None:
        return None
    return "; ".join(
        [f"default {f.default!r}", *bounds(f), *([f.description] if f.description else [])]
    )


def _type_name(annotation: object) -> str:
    if get_origin(annotation) is Literal:
        return "|".join(str(a) for a in get_args(annotation))
    return getattr(annotation, "__name__", None) or str(annotation).replace("typing.", "")


def _ports(ports: dict) -> str:
    return ", ".join(f"{p}: {t.__name__}" for p, t in ports.items()) or "-"


def describe(name: str) -> str:
    """Ports and params of one node type."""
    cls: type[Node] = resolve(name)
    lines = [f"{name}  ({cls.__module__}:{cls.__name__}, {cls.kind})", f"  {cls.doc()}", ""]
    required = cls.required()
    ins = [
        f"{p}: {t.__name__}" + ("" if p in required else " (optional)")
        for p, t in cls.inputs.items()
    ]
    lines.append("  inputs:  " + (", ".join(ins) or "-"))
    lines.append("  outputs: " + _ports(cls.outputs))
    fields = cls.Params.model_fields
    lines.append("  params:" + ("" if fields else " none"))
    width = max((len(k) for k in fields), default=0)
    for key, f in fields.items():
        ann = _type_name(f.annotation)
        extra = "  ".join(x for x in (" ".join(bounds(f)), f.description or "") if x)
        live = " [live]" if key in cls.live_params else ""
        lines.append(f"    {key:<{width}}  {ann} = {f.default!r}{live}  {extra}".rstrip())
    if cls.live_params:
        lines.append(
            "  [live]: `rvdslam param set NODE.PARAM VALUE` changes it while the node runs"
        )
    return "\n".join(lines)


def overview() -> str:
    """One line per registered node type."""
    rows = []
    for short in catalog():
        try:
            cls = resolve(short)
        except Exception as exc:  # a broken plug-in must not hide the others
            rows.append(f"{short:<18} (cannot load: {exc})")
            continue
        rows.append(
            f"{short:<18} {cls.kind:<9} in: {_ports(cls.inputs):<34} out: {_ports(cls.outputs):<34} {cls.doc()}"
        )
    return "\n".join(rows) + "\n\n`rvdslam nodes NAME` shows a node's params."
