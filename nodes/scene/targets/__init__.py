"""The target library: bodies of different character for the scenario's `target:` param.

Each body is one module with a `*_mesh(seed) -> SceneMesh` in its body frame (origin at the
centre of mass, which the motion turns about; z the nominal spin axis) and a rough principal
inertia for true tumbling (`motion: tumble`; ratios only, from the shape and where the mass
is). `geo`, the reference mock-up, is the default, so older graphs and results stay valid.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rvdslam.nodes.scene.mesh import SceneMesh


@dataclass(frozen=True)
class Target:
    """A library body: its mesh builder, a one-line description, principal inertia ratios
    (x, y, z) and what makes it easy or hard to track."""

    name: str
    builder: str  # "module:function" in this package, imported on build (Open3D is heavy)
    summary: str
    inertia: tuple[float, float, float]
    character: str

    def build(self, seed: int) -> SceneMesh:
        """The body's mesh for `seed`, in its body frame."""
        module, function = self.builder.split(":")
        return getattr(importlib.import_module(f"{__name__}.{module}"), function)(seed)


TARGETS: dict[str, Target] = {
    t.name: t
    for t in (
        Target("geo", "geo:satellite_mesh", "GEO satellite mock-up: bus, two wings, dish (1.0 m span)",
               (0.45, 0.85, 1.0), "asymmetric details on every face: the reference"),
        Target("upper_stage", "upper_stage:upper_stage_mesh", "rocket upper stage: cylinder and nozzle (1.0 m)",
               (0.25, 0.98, 1.0), "near-symmetric: end-on, roll about its axis barely observable"),
        Target("cubesat", "cubesat:cubesat_mesh", "6U cubesat with two deployed wings (1.0 m span)",
               (0.5, 0.8, 1.0), "small bus, thin panels seen edge-on twice a turn"),
        Target("box_wing", "box_wing:box_wing_mesh", "box-wing satellite: one wing, antenna boom (1.0 m)",
               (0.55, 0.85, 1.0), "strongly asymmetric, centre of mass off the bus"),
        Target("debris", "debris:debris_mesh", "irregular fragment, shape from the seed (0.55 m)",
               (0.5, 0.8, 1.0), "no symmetry, no straight edges but a torn plate"),
        Target("sphere", "sphere:sphere_mesh", "near-featureless white sphere, 0.6 m, one stub",
               (1.0, 0.98, 0.96), "rotation unobservable but while the stub is in view"),
    )
}  # fmt: skip
TARGET_NAMES: tuple[str, ...] = tuple(TARGETS)


def target(name: str) -> Target:
    """The library target `name`; a ValueError naming the choices if there is none."""
    if name not in TARGETS:
        raise ValueError(f"unknown target {name!r}; choose from {', '.join(TARGET_NAMES)}")
    return TARGETS[name]
