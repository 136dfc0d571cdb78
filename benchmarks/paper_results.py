"""Tables of keyhole runs beside the paper's numbers (for docs/results.md).

    python benchmarks/paper_results.py RUN_DIR [RUN_DIR ...]

Reads each run's ``summary.json`` and ``scene_resolved.json`` and prints one markdown row per
run: resolution, particles, steps, wall time, and the keyhole depth and aspect ratio
(depth / spot radius, the paper's measure) at the paper's times 0.5, 1.0, 1.5 and 2.0 ms
(where the run reached them), plus the energy book.

The paper (Hu et al., §5.1): iron, 3 kW, 0.3 mm spot — aspect ratio ≈ 1 at 0.5 ms and ≈ 2 at
1.5 ms; §5.2: aluminium seam weld — aspect ratio slightly above 1.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

TIMES_MS = (0.5, 1.0, 1.5, 2.0)


def _at(keyhole, t_ms, key):
    for k in keyhole:
        if abs(k["t"] * 1e3 - t_ms) < 1e-6:
            return k[key]
    return None


def row(run_dir: Path) -> str:
    s = json.loads((run_dir / "summary.json").read_text())
    sc = json.loads((run_dir / "scene_resolved.json").read_text())["scene"]
    kh = s["keyhole"]
    cells = []
    for t in TIMES_MS:
        ar = _at(kh, t, "aspect_ratio")
        d = _at(kh, t, "depth_m")
        cells.append("–" if ar is None else f"{ar:.2f} ({d * 1e6:.0f} µm)")
    last = kh[-1] if kh else {"t": 0.0, "aspect_ratio": 0.0, "depth_m": 0.0}
    e = s["energy"]
    res = e.get("residual_rel")
    return (f"| {s['scene']} | {sc['solver']['dx'] * 1e6:.0f} | {s['particles_initial']} | {s['steps']} "
            f"| {s['wall_time_s'] / 60:.1f} | " + " | ".join(cells)
            + f" | {last['aspect_ratio']:.2f} at {last['t'] * 1e3:.1f} ms "
            f"| {e['absorbed_J'] / max(e['laser_J'], 1e-300):.3f} | {s['particles_evaporated']} "
            f"| {'–' if res is None else f'{res:.1e}'} |")


HEADER = ("| scene | dx [µm] | particles | steps | wall [min] | AR @0.5 ms | AR @1.0 ms | AR @1.5 ms "
          "| AR @2.0 ms | last exchange | absorbed/laser | evaporated | energy residual |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def main(argv=None) -> int:
    dirs = [Path(a) for a in (argv if argv is not None else sys.argv[1:])]
    if not dirs:
        print(__doc__)
        return 2
    print(HEADER)
    for d in dirs:
        print(row(d))
    return 0


if __name__ == "__main__":
    sys.exit(main())
