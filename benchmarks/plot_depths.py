"""Keyhole depth against time of several runs in one figure (for docs/results.md).

    python benchmarks/plot_depths.py OUT.png LABEL=RUN_DIR [LABEL=RUN_DIR ...] [--paper]

Each run's axial depth per exchange (``summary.json`` → ``keyhole``); with ``--paper`` the
paper's two points for the iron spot weld (AR 1 at 0.5 ms and 2 at 1.5 ms, spot radius
0.15 mm: 150 and 300 µm, Hu et al. §5.1) are drawn as well.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(argv=None):
    args = list(argv if argv is not None else sys.argv[1:])
    paper = "--paper" in args
    args = [a for a in args if a != "--paper"]
    if len(args) < 2 or any("=" not in a for a in args[1:]):
        print(__doc__)
        return 2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for spec in args[1:]:
        label, run = spec.split("=", 1)
        s = json.loads((Path(run) / "summary.json").read_text())
        kh = s["keyhole"]
        ax.plot([k["t"] * 1e3 for k in kh], [k["depth_m"] * 1e6 for k in kh], "o-", ms=3,
                label=f"{label} ({s['wall_time_s'] / 60:.1f} min)")
    if paper:
        ax.plot([0.5, 1.5], [150, 300], "k*", ms=12, label="Hu et al. §5.1 (AR 1, 2)")
    ax.set_xlabel("time [ms]")
    ax.set_ylabel("keyhole depth on the axis [µm]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args[0], dpi=110)
    print(f"wrote {args[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
