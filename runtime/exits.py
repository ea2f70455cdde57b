"""Exit codes of every `rvdslam` command, defined once."""

EXIT_OK = 0  # done
EXIT_FAILED = 1  # a node (or a sweep point) failed, or a process vanished
EXIT_USAGE = 2  # the graph, a sweep file or the command line is wrong: nothing ran
EXIT_INTERRUPTED = 130  # Ctrl-C / SIGTERM: outputs flushed, results written for what finished
