"""Tables for docs/results.md (issue 11 item 5): one weld at several particle spacings dx.

    python benchmarks/dx_series.py DIR [DIR ...]      # run folders, coarsest first

For each run folder (written by ``keyhole run``; a run cut short or still going is read from
what its summary holds) it prints one row: dx, particles, the axial depth and the deepest
surface at 0.5, 1.0, 1.5 and 2.0 ms (linear between the two traces around each time,
``exchange_trigger.depth_at``), the energy absorbed by 1.0 and 2.0 ms, evaporated mass,
ejected particles (and of them those taken out for their density), the energy book's
residual, steps and wall time. Then, for every quantity, the relative difference between
successive resolutions, (Q(dx_k+1) − Q(dx_k)) / Q(dx_k+1): the series converges where these
shrink; the issue asks the two finest to agree within 10 %. With three resolutions at a
constant refinement ratio r (50/35/25 µm: r ≈ 1.41) and differences that shrink with one
sign, the observed order p = ln(d1/d2)/ln r and the Richardson value Q* = Q_3 + d2/(r^p − 1)
(Roache 1998, §5.4) with |Q* − Q_3| as its error are printed; otherwise the band.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from exchange_trigger import depth_at  # noqa: E402
from paper_departures import absorbed_by  # noqa: E402

TIMES = (0.5e-3, 1.0e-3, 1.5e-3, 2.0e-3)


def load(folder) -> dict:
    """The run's ``summary.json``; for a run cut short (no summary) what its checkpoint holds:
    the keyhole records, exchanges, book and counters up to the checkpoint's time (the energy
    residual is not known there and reads –)."""
    folder = Path(folder)
    if (folder / "summary.json").is_file():
        return json.loads((folder / "summary.json").read_text())
    from sph_server.run.output import read_checkpoint

    state, meta = read_checkpoint(folder / "checkpoint.npz")
    r = meta["runner"]
    scene = json.loads((folder / "scene_resolved.json").read_text())["scene"]
    full = 2 ** len(scene.get("domain", {}).get("symmetry", []))
    ev = r["evaporated"]  # phase change [mass, energy, count] + ejection [mass, energy, count, ...]
    return {"scene": scene["name"] + " (to its checkpoint)", "sim_time_s": float(state["scalars"][0]),
            "keyhole": r["keyhole"], "exchange_log": r["exchanges"],
            "particles_initial": r["particles_initial"], "resolution": {"dx_m": scene["solver"]["dx"]},
            "evaporated_mass_kg": full * ev[0], "particles_ejected": int(ev[5]),
            "particles_density_out": int(ev[6]) if len(ev) > 6 else 0,
            "energy": {"residual_rel": None}, "steps": meta["stats"]["steps"],
            "wall_time_s": r["wall_s"], "stability": {}}


def quantities(s: dict) -> dict:
    """The compared numbers of one run's summary, by name (None where the run has not got there)."""
    q = {}
    for t in TIMES:
        q[f"axial {t * 1e3:.1f} ms [um]"] = _scale(depth_at(s["keyhole"], t, "depth_m"), 1e6)
        q[f"deepest {t * 1e3:.1f} ms [um]"] = _scale(depth_at(s["keyhole"], t, "lowest_surface_m"), 1e6)
    for t in (1.0e-3, 2.0e-3):
        q[f"absorbed by {t * 1e3:.1f} ms [J]"] = (absorbed_by(s, t) if s["sim_time_s"] >= t - 1e-12
                                                  else None)
    return q


def _scale(x, k):
    return None if x is None else x * k


def _f(x, fmt):
    return "–" if x is None else format(x, fmt)


def row(s: dict) -> str:
    q = quantities(s)
    e = s["energy"]
    axial = " / ".join(_f(q[f"axial {t * 1e3:.1f} ms [um]"], ".0f") for t in TIMES)
    deep = " / ".join(_f(q[f"deepest {t * 1e3:.1f} ms [um]"], ".0f") for t in TIMES)
    return (f"| {s['resolution']['dx_m'] * 1e6:.0f} | {s['particles_initial']} | {axial} | {deep} "
            f"| {_f(q['absorbed by 1.0 ms [J]'], '.3f')} / {_f(q['absorbed by 2.0 ms [J]'], '.3f')} "
            f"| {s['evaporated_mass_kg'] * 1e9:.1f} | {s['particles_ejected']} "
            f"({s.get('particles_density_out', s['stability'].get('density_out', 0))}) | {_f(e['residual_rel'], '.1e')} | {s['steps']} "
            f"| {s['wall_time_s'] / 60:.1f} | {s['sim_time_s'] * 1e3:.2f} |")


HEADER = ("| dx [µm] | particles | axial depth @0.5 / 1.0 / 1.5 / 2.0 ms [µm] "
          "| deepest surface @0.5 / 1.0 / 1.5 / 2.0 ms [µm] | absorbed by 1.0 / 2.0 ms [J] "
          "| evaporated [µg] | ejected (for density) | residual | steps | wall [min] "
          "| simulated [ms] |\n|---|---|---|---|---|---|---|---|---|---|---|")


def convergence(summaries) -> str:
    """Relative differences between successive resolutions and, with three, Richardson."""
    dxs = [s["resolution"]["dx_m"] * 1e6 for s in summaries]
    qs = [quantities(s) for s in summaries]
    pairs = [f"{dxs[k]:.0f}→{dxs[k + 1]:.0f}" for k in range(len(dxs) - 1)]
    out = ["| quantity | " + " | ".join(f"dx {d:.0f}" for d in dxs) + " | "
           + " | ".join(f"rel. diff {p}" for p in pairs) + " | order p, extrapolated (error) or band |",
           "|---" * (2 + len(dxs) + len(pairs)) + "|"]
    for key in qs[0]:
        v = [q[key] for q in qs]
        fmt = ".3f" if "[J]" in key else ".0f"
        rel = [("–" if a is None or b is None or b == 0 else f"{100 * (b - a) / b:+.1f} %")
               for a, b in zip(v, v[1:])]
        tail = "–"
        if len(v) == 3 and None not in v:
            r = math.sqrt((dxs[0] / dxs[1]) * (dxs[1] / dxs[2]))
            d1, d2 = v[1] - v[0], v[2] - v[1]
            if d1 != 0 and 0 < d2 / d1 < 1:
                p = math.log(d1 / d2) / math.log(r)
                corr = d2 / (r ** p - 1)
                tail = f"p = {p:.2f}, {v[2] + corr:{fmt}} ± {abs(corr):{fmt}}"
            else:
                why = "grow" if d1 != 0 and d2 / d1 >= 1 else "change sign"
                tail = f"differences {why}: band {min(v):{fmt}}–{max(v):{fmt}}"
        out.append(f"| {key} | " + " | ".join(_f(x, fmt) for x in v) + " | " + " | ".join(rel)
                   + f" | {tail} |")
    return "\n".join(out)


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else list(argv)
    if not args:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    summaries = [load(f) for f in args]
    print(HEADER)
    for s in summaries:
        print(row(s))
    print()
    print(convergence(summaries))
    return 0


if __name__ == "__main__":
    sys.exit(main())
