"""Domain commands of the `rvdslam` CLI (`scenario`, `record`, `eval`, `view`): one per module,
each a `main(argv) -> exit code`. The runtime's CLI dispatches to them by name."""
