"""The built-in nodes by short name (the `rvdslam.catalogs` entry point points here)."""

NODES: dict[str, str] = {
    "counter_source": "rvdslam.nodes.drivers.counter:CounterSource",
    "count_sink": "rvdslam.nodes.sinks.count:CountSink",
}
