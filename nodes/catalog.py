"""The built-in nodes by short name (the `rvdslam.catalogs` entry point points here)."""

NODES: dict[str, str] = {
    "evaluator": "rvdslam.nodes.sinks.evaluator:Evaluator",
}
