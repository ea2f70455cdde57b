"""One rendered colour and depth frame of the scenario per lighting preset -> figures/lighting.png.

.venv/bin/python bench/figures_lighting.py [--spin-deg 40] [--out bench/figures/lighting.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rvdslam.nodes.drivers.scenario import Scenario  # noqa: E402
from rvdslam.nodes.scene.render import LIGHTING  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spin-deg", type=float, default=200.0, help="spin angle of the frame [deg]")
    ap.add_argument("--out", default=str(Path(__file__).parent / "figures" / "lighting.png"))
    args = ap.parse_args()

    fig, axes = plt.subplots(3, len(LIGHTING), figsize=(4.2 * len(LIGHTING), 11.0))
    for col, name in enumerate(LIGHTING):
        f = Scenario(lighting=name, start_deg=args.spin_deg, frames=1, seed=0).frame(0)
        axes[0, col].imshow(f.color)
        axes[0, col].set_title(name)
        axes[1, col].imshow(f.color[70:290, 150:370])  # the target, 2x
        depth = np.ma.masked_equal(f.depth_m(), 0.0)
        im = axes[2, col].imshow(depth, cmap="turbo", vmin=1.4, vmax=3.8)
        axes[2, col].set_facecolor("black")
        for ax in axes[:, col]:
            ax.set_xticks([])
            ax.set_yticks([])
    axes[0, 0].set_ylabel("colour (RGB, registered)")
    axes[1, 0].set_ylabel("colour, the target enlarged")
    axes[2, 0].set_ylabel("depth (black: invalid)")
    fig.colorbar(im, ax=axes[2, :].tolist(), fraction=0.012, pad=0.01, label="depth [m]")
    fig.suptitle(
        "scenario: GEO satellite mock-up at 2 m, Kinect v2 512x424 "
        f"(spin {args.spin_deg:g} deg, stand and cloth-covered wall behind)"
    )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90, bbox_inches="tight")
    print(f"lighting_figure {args.out}")


if __name__ == "__main__":
    main()
