"""One solid substep on the quick weld's plate, rate form against total Lagrangian, back to back.

Builds ``scenes/quick_spot_weld.toml`` elastic (``benchmarks/elastic_weld.py``'s edit: contact
support, ``solid_substeps = "auto"``, ``solid_mass_scaling = 64``) once per
``[solver] solid_formulation`` at t = 0 (8000 solid rows on 1200 wall rows), compiles both,
then times in one process, alternating the two so that the machine's load falls on both
alike: one substep as ``Simulation._multirate_step`` runs it (predict, the solid's fast rates,
correct) ``--repeat`` times each, and the total-Lagrangian reference build
(``tl_reference``, once per neighbour build or phase change).  Prints ms per call (median and
min over rounds) and the pair counts::

    NUMBA_NUM_THREADS=1 nice -n 10 python benchmarks/solid_substep_cost.py [--repeat 20] [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.elastic_weld import scene_text  # noqa: E402
from sph_server.base.scene import load_scene  # noqa: E402
from sph_server.solid.elastic_solid import solid_substep_correct, solid_substep_predict  # noqa: E402
from sph_server.solid.total_lagrangian import tl_substep_correct, tl_substep_predict  # noqa: E402
from sph_server.solver.simulation import Simulation  # noqa: E402


def build(formulation, folder):
    text = scene_text("quick", 5e-5, True, "auto", 64.0, 0, "contact",
                      formulation=formulation)
    path = Path(folder) / f"quick_{formulation}.toml"
    path.write_text(text)
    return Simulation.from_scene(load_scene(path))


def substep(sim, dts):
    """One substep of ``_multirate_step``'s loop (its arrays, its kernels)."""
    p = sim.particles
    if sim.tl:
        tl_substep_predict(p.x, p.v, sim.a_fast, sim.a, sim.solid, dts, sim.v_sub0, sim.x0,
                           sim.disp2)
        sim._solid_fast_rates(sim.a_fast_new, sim.drho_fast_new, sim.dS_new, p.T)
        tl_substep_correct(p.v, sim.v_sub0, sim.a_fast, sim.a_fast_new, sim.a, sim.solid, dts)
    else:
        solid_substep_predict(p.x, p.v, p.rho, sim.S, sim.a_fast, sim.a, sim.drho_fast, sim.dS,
                              sim.solid, dts, sim.v_sub0, sim.rho_sub0, sim.S_sub0, sim.x0,
                              sim.disp2)
        sim._solid_fast_rates(sim.a_fast_new, sim.drho_fast_new, sim.dS_new, p.T)
        solid_substep_correct(p.v, p.rho, sim.S, sim.v_sub0, sim.rho_sub0, sim.S_sub0,
                              sim.a_fast, sim.drho_fast, sim.dS, sim.a_fast_new,
                              sim.drho_fast_new, sim.dS_new, sim.a, sim.solid, dts)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        sims = {f: build(f, tmp) for f in ("updated", "total_lagrangian")}
    for sim in sims.values():
        np.copyto(sim.x0, sim.particles.x)
    dts = {f: sim._elastic_dt(0.0) for f, sim in sims.items()}
    for f, sim in sims.items():  # compile
        substep(sim, dts[f])
    tl = sims["total_lagrangian"]
    times = {"updated": [], "total_lagrangian": [], "tl_reference": []}
    for _ in range(args.rounds):
        for f, sim in sims.items():
            t0 = time.perf_counter()
            for _ in range(args.repeat):
                substep(sim, dts[f])
            times[f].append((time.perf_counter() - t0) / args.repeat * 1e3)
        t0 = time.perf_counter()
        tl._tl_update_reference()
        times["tl_reference"].append((time.perf_counter() - t0) * 1e3)
    sim = sims["updated"]
    solid = sim.solid.view(bool)
    ref = tl.tl_ref
    out = {"solid_rows": int(solid.sum()), "neighbour_entries_of_solid_rows":
           int(sum(sim.nbr_start[i + 1] - sim.nbr_start[i] for i in np.flatnonzero(solid))),
           "tl_reference_pairs": int(ref["start"][-1]),
           "tl_contact_walls": int(ref["wall_start"][-1]),
           "ms": {k: {"median": statistics.median(v), "min": min(v)} for k, v in times.items()},
           "repeat": args.repeat, "rounds": args.rounds}
    out["ratio_median"] = out["ms"]["updated"]["median"] / out["ms"]["total_lagrangian"]["median"]
    print(json.dumps(out, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
