"""One line per figure, the same in every bench: `name value unit [x ratio vs peer]`."""

from __future__ import annotations

import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# the real Kinect frames with ground truth, where CI lays the shared data: beside the checkout
# (RVDSLAM_DATA elsewhere, e.g. for a git worktree that is not beside it)
REDKITCHEN = Path(os.environ.get("RVDSLAM_DATA", REPO.parent / "shared" / "data")) / "redkitchen-50"
if str(REPO) not in sys.path:  # benches import the test nodes and data helpers
    sys.path.insert(0, str(REPO))


def figure(
    name: str,
    value: float,
    unit: str,
    ratio: float | None = None,
    peer: str | None = None,
    goal: str | None = None,
) -> str:
    """Print and return one figure line."""
    line = f"{name:<44} {value:>12.4g} {unit:<6}"
    if ratio is not None:
        line += f"  x{ratio:.3g} vs {peer}"
    if goal:
        line += f"  (goal: {goal})"
    print(line, flush=True)
    return line
