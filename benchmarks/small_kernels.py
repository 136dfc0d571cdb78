"""Per-call time of the small kernels at 1 and 2 numba threads, optionally beside a busy process.

A 3D scene of 20 x 20 x 20 solid iron particles (dx = 50 µm, skin 0.25) with a 10 x 10 x 5
liquid pool on top: ``SurfaceTensionCSF.compute`` (three pair loops over the liquid's rows),
``Simulation._thermal`` (T, k, c of every particle) and a whole rate evaluation
(``Simulation._evaluate``), each timed over repeated calls at 1 and at 2 threads. With
``--busy`` a second process spinning on one core (``python -c 'while 1: pass'``) runs beside
it, the load under which parallel regions this short used to be many times slower than one
thread (benchmarks/README.md, "Weld step").

Usage:  python benchmarks/small_kernels.py [--busy]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def measure() -> dict:
    import numba

    from sph_server.base.scene import scene_from_dict
    from sph_server.solver.simulation import Simulation
    from sph_server.surface.surface_tension import SurfaceTensionCSF

    dx = 5e-5
    sc = scene_from_dict({
        "name": "small_kernels", "dim": 3, "end_time": 1.0, "material": "iron",
        "physics": {"fluid": True, "heat_conduction": True, "gravity": True},
        "fluid": {"c0": 150.0, "rho0": 7874.0}, "solver": {"dx": dx, "skin_factor": 0.25},
        "box": [{"kind": "solid", "lower": [0, 0, 0], "upper": [20 * dx, 20 * dx, 20 * dx],
                 "temperature": 300.0},
                {"kind": "fluid", "lower": [5 * dx, 5 * dx, 20 * dx],
                 "upper": [15 * dx, 15 * dx, 25 * dx], "temperature": 2000.0}]})
    sim = Simulation.from_scene(sc)
    st = SurfaceTensionCSF(1.8, -4e-4, 1800.0)
    sim.register_term(st)
    p = sim.particles
    calls = {"surface_tension": (lambda: st.compute(sim), 200),
             "thermal_fields": (lambda: sim._thermal(p.h), 200),
             "evaluate": (lambda: sim._evaluate(sim.a_new, sim.drho_new, sim.dh_new,
                                                sim.dS_new), 30)}
    out = {"n": p.n, "liquid": int(sim.mobile.sum()), "load_avg_1min": os.getloadavg()[0]}
    for threads in (1, 2):
        numba.set_num_threads(threads)
        for name, (fn, reps) in calls.items():
            fn()
            t0 = time.perf_counter()
            for _ in range(reps):
                fn()
            out[f"{name}_{threads}t_ms"] = (time.perf_counter() - t0) / reps * 1e3
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--busy", action="store_true", help="a spinning process beside")
    args = ap.parse_args(argv)
    busy = subprocess.Popen([sys.executable, "-c", "while 1: pass"]) if args.busy else None
    try:
        out = measure()
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()
    out["busy"] = args.busy
    for name in ("surface_tension", "thermal_fields", "evaluate"):
        a, b = out[f"{name}_1t_ms"], out[f"{name}_2t_ms"]
        print(f"{name}: 1 thread {a:.3f} ms, 2 threads {b:.3f} ms ({b / a:.2f}x)")
    print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in out.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
