"""`python -m rvdslam`: the `rvdslam` command."""

import os
import sys

if __name__ == "__main__":
    # `python -m` puts the working directory first on sys.path; rvdslam imports no code from
    # it (plug-ins come from PYTHONPATH or the graph's folder), so take it off again.
    if not sys.flags.safe_path and sys.path and sys.path[0] in ("", os.getcwd()):
        del sys.path[0]
    from rvdslam.runtime.cli import main

    os.environ.setdefault("RERUN_ANALYTICS", "0")
    sys.exit(main())
