"""The target library: each body's colour and depth at two angles -> figures/targets.png.

.venv/bin/python bench/figures_targets.py [--out bench/figures/targets.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rvdslam.nodes.drivers.scenario import Scenario  # noqa: E402
from rvdslam.nodes.scene.targets import TARGETS  # noqa: E402

ANGLES = (0, 120)  # spin angles shown [deg]
CROP = (slice(50, 330), slice(110, 410))  # the target and its surroundings [px]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).parent / "figures" / "targets.png"))
    args = ap.parse_args()
    rows = 2 * len(ANGLES)
    fig, axes = plt.subplots(rows, len(TARGETS), figsize=(2.9 * len(TARGETS), 2.6 * rows))
    for col, name in enumerate(TARGETS):
        s = Scenario(target=name, spin_rate_dps=10.0, frames=max(ANGLES) * 3 // 2 + 1)
        for k, deg in enumerate(ANGLES):
            f = s.frame(round(deg * 1.5))  # 10 deg/s at 15 Hz: 1.5 frames per degree
            axes[2 * k, col].imshow(f.color[CROP])
            depth = np.ma.masked_equal(f.depth_m()[CROP], 0.0)
            axes[2 * k + 1, col].imshow(depth, cmap="turbo", vmin=1.4, vmax=2.6)
            axes[2 * k + 1, col].set_facecolor("black")
        axes[0, col].set_title(name)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    for k, deg in enumerate(ANGLES):
        axes[2 * k, 0].set_ylabel(f"colour, {deg} deg")
        axes[2 * k + 1, 0].set_ylabel(f"depth 1.4-2.6 m, {deg} deg")
    fig.suptitle("scenario target library at 2 m, Kinect v2 512x424, lab lighting (spin)")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=60, bbox_inches="tight")
    print(f"targets_figure {args.out}")


if __name__ == "__main__":
    main()
