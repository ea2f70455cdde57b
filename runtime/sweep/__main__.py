"""`python -m rvdslam.runtime.sweep` is `rvdslam sweep`."""

import sys

from rvdslam.runtime.sweep.cli import main

sys.exit(main())
