"""Domain commands of the `rvdslam` CLI (`scenario`, `record`, `eval`, `view`): one per module,
each a `main(argv) -> exit code`, registered as `rvdslam.commands` entry points in pyproject."""
