"""Table rows for docs/results.md ("The paper, side by side") from spot-weld run folders.

    python benchmarks/paper_departures.py DIR [DIR ...]

For each run folder (written by ``keyhole run``) it prints one row: the axial depth
(``summary.json["keyhole"][...]["depth_m"]``, the first surface a line down the beam axis
meets) and the deepest surface point (``lowest_surface_m``) at 0.5, 1.0 and 1.5 ms, the aspect
ratio, the energy absorbed by 1.5 ms (Σ over exchanges of the absorbed power times the time
to the next exchange, so that runs of different lengths compare), the evaporated mass and
energy, the ejected particles and energy, the energy book's residual, steps and wall time.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

TIMES = (0.5e-3, 1.0e-3, 1.5e-3)
T_ABSORBED = 1.5e-3


def keyhole_at(rows, t):
    """The keyhole record at time t (None when the run did not reach it)."""
    best = min(rows, key=lambda r: abs(r["t"] - t))
    return best if abs(best["t"] - t) < 1e-9 else None


def absorbed_by(summary, t_end):
    """Energy absorbed up to t_end [J]: each exchange's absorbed power held to the next one."""
    log = summary["exchange_log"]
    total = 0.0
    for rec, nxt in zip(log, log[1:] + [None]):
        t1 = min(nxt["t"] if nxt else summary["sim_time_s"], t_end)
        if rec["t"] < t1:
            total += rec["absorbed_W"] * (t1 - rec["t"])
    return total


def row(folder) -> str:
    s = json.loads((Path(folder) / "summary.json").read_text())
    e = s["energy"]
    recs = [keyhole_at(s["keyhole"], t) for t in TIMES]

    def um(r, key):
        return "–" if r is None else f"{r[key] * 1e6:.0f}"

    def ar(r):
        return "–" if r is None else f"{r['aspect_ratio']:.2f}"

    laser_W = e["laser_J"] / s["sim_time_s"]
    absorbed = absorbed_by(s, T_ABSORBED)
    return (f"| {s['scene']} | {' / '.join(um(r, 'depth_m') for r in recs)} "
            f"| {' / '.join(um(r, 'lowest_surface_m') for r in recs)} "
            f"| {ar(recs[0])} / {ar(recs[2])} "
            f"| {absorbed:.3f} ({absorbed / (laser_W * T_ABSORBED):.3f}) "
            f"| {s['evaporated_mass_kg'] * 1e9:.1f}, {e['evaporated_J']:.3f} "
            f"| {s['particles_ejected']}, {e['ejected_J']:.3f} | {e['residual_rel']:.1e} "
            f"| {s['steps']} | {s['wall_time_s'] / 60:.1f} |")


HEADER = ("| run | axial depth @0.5 / 1.0 / 1.5 ms [µm] | deepest surface @0.5 / 1.0 / 1.5 ms [µm] "
          "| AR @0.5 / 1.5 ms (axial) | absorbed by 1.5 ms [J] (/laser) | evaporated [µg, J] "
          "| ejected [particles, J] | residual | steps | wall [min] |\n"
          "|---|---|---|---|---|---|---|---|---|---|")


def main(argv=None) -> int:
    folders = sys.argv[1:] if argv is None else argv
    if not folders:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    print(HEADER)
    for folder in folders:
        print(row(folder))
    return 0


if __name__ == "__main__":
    sys.exit(main())
