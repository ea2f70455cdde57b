"""`rvdslam graph GRAPH --out graph.png`: a graph drawn with its machines and process groups.

With Graphviz (`dot` on PATH) the picture is Graphviz's layout of `to_dot(graph)`; without it,
a layered layout drawn with matplotlib (each node in the column of its longest path from a
source). Machines are coloured boxes (clusters in Graphviz), process groups are named on
their nodes, every edge is labelled `output -> input`, telemetry inputs are dashed.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from rvdslam.runtime.graph import TELEMETRY, Graph

COLOURS = ("#dbe9f6", "#fde2c8", "#d9f0d3", "#eadcf2", "#fbe3e8", "#f4f1c9")


def _label(graph: Graph, name: str) -> str:
    spec = graph.nodes[name]
    extra = f"\\nprocess {spec.process}" if spec.process else ""
    return f"{name}\\n({spec.type.split(':')[-1]}){extra}"


def to_dot(graph: Graph) -> str:
    """The graph as Graphviz DOT text: a cluster per machine, edges `output -> input`."""
    lines = [
        f'digraph "{graph.name}" {{',
        "  rankdir=LR;",
        '  node [shape=box, style="rounded,filled", fillcolor=white, fontname=Helvetica];',
    ]
    machines = sorted({s.machine for s in graph.nodes.values() if s.machine})
    for k, machine in enumerate(machines):
        lines.append(
            f'  subgraph "cluster_{machine}" {{ label="machine {machine}"; style=filled; fillcolor="{COLOURS[k % len(COLOURS)]}";'
        )
        lines += [
            f'    "{n}" [label="{_label(graph, n)}"];'
            for n, s in graph.nodes.items()
            if s.machine == machine
        ]
        lines.append("  }")
    lines += [
        f'  "{n}" [label="{_label(graph, n)}"];' for n, s in graph.nodes.items() if not s.machine
    ]
    if any(i.source_node == TELEMETRY for s in graph.nodes.values() for i in s.inputs.values()):
        lines.append(f'  "{TELEMETRY}" [shape=ellipse, style=dashed, label="telemetry"];')
    for name, spec in graph.nodes.items():
        for port, i in spec.inputs.items():
            if i.source_node == TELEMETRY:
                lines.append(f'  "{TELEMETRY}" -> "{name}" [style=dashed, label="{port}"];')
            else:
                lines.append(
                    f'  "{i.source_node}" -> "{name}" [label="{i.source_port} -> {port}"];'
                )
    return "\n".join(lines + ["}"]) + "\n"


def columns(graph: Graph) -> dict[str, int]:
    """Each node's column: the length of its longest path from a source (cycles are refused
    by validation, so this terminates)."""
    col: dict[str, int] = {}

    def depth(name: str) -> int:
        if name not in col:
            ups = [
                i.source_node
                for i in graph.nodes[name].inputs.values()
                if i.source_node in graph.nodes
            ]
            col[name] = 1 + max((depth(u) for u in ups), default=-1)
        return col[name]

    for name in graph.nodes:
        depth(name)
    return col


def draw_matplotlib(graph: Graph, out: Path) -> Path:
    """The layered drawing, for machines without Graphviz."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    col = columns(graph)
    rows: dict[int, int] = {}
    pos: dict[str, tuple[float, float]] = {}
    for name in graph.nodes:
        rows[col[name]] = rows.get(col[name], 0) + 1
        pos[name] = (3.0 * col[name], -1.4 * (rows[col[name]] - 1))
    machines = sorted({s.machine for s in graph.nodes.values() if s.machine})
    colour = {m: COLOURS[k % len(COLOURS)] for k, m in enumerate(machines)}
    fig, ax = plt.subplots(
        figsize=(2.6 * (max(col.values()) + 1) + 1, 1.3 * max(rows.values()) + 1.5)
    )
    for name, spec in graph.nodes.items():
        for port, i in spec.inputs.items():
            if i.source_node not in pos:
                continue
            (x0, y0), (x1, y1) = pos[i.source_node], pos[name]
            ax.annotate(
                "", (x1 - 0.9, y1), (x0 + 0.9, y0), arrowprops={"arrowstyle": "->", "lw": 1}
            )
            ax.text(
                (x0 + x1) / 2,
                (y0 + y1) / 2 + 0.12,
                f"{i.source_port} -> {port}",
                fontsize=7,
                ha="center",
            )
    for name, (x, y) in pos.items():
        spec = graph.nodes[name]
        face = colour.get(spec.machine or "", "white")
        label = _label(graph, name).replace("\\n", "\n")
        ax.text(
            x,
            y,
            label,
            ha="center",
            va="center",
            fontsize=8,
            bbox={"boxstyle": "round", "fc": face},
        )
    for m in machines:
        ax.plot([], [], "s", color=colour[m], label=f"machine {m}", ms=10)
    if machines:
        ax.legend(loc="lower right", fontsize=8)
    ax.set_xlim(-1.5, 3.0 * max(col.values()) + 1.5)
    ax.set_ylim(-1.4 * max(rows.values()), 1.0)
    ax.set_axis_off()
    ax.set_title(f"graph {graph.name} ({graph.mode})")
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return out


def draw(graph: Graph, out: Path, engine: str = "auto") -> str:
    """Draw `graph` to `out` (png, svg or pdf by suffix); returns the engine used."""
    out.parent.mkdir(parents=True, exist_ok=True)
    dot = shutil.which("dot")
    if engine == "graphviz" or (engine == "auto" and dot):
        if dot is None:
            raise FileNotFoundError("Graphviz's `dot` is not installed (apt-get install graphviz)")
        fmt = out.suffix.lstrip(".").lower() or "png"
        subprocess.run(
            [dot, f"-T{fmt}", "-o", str(out)], input=to_dot(graph), text=True, check=True
        )
        return "graphviz"
    draw_matplotlib(graph, out)
    return "matplotlib"
