"""Throughput of one SPH step: 3D, Wendland C2, h/dx = 1.3, fluid + heat conduction.

A liquid iron block (n^3 particles, T = 2000 K, constant-k iron) in a tank (1.5 L long) of three
layers of adiabatic wall particles, gravity on: the 3D dam-break set-up.  Reports, per N: time per step
(neighbour list reused with its skin; builds amortised as they happen), particle-neighbour
interactions per second (pairs within 2h with a fluid destination, each counted once per
destination; wall destinations do cheaper work and are not counted), the time of one
neighbour build (cell sort + count + fill), the memory per particle (the bytes of the arrays the
simulation holds, the peak of the temporaries a step allocates, and the process's peak resident
size), and the first-call compile time with an empty (cold) and a filled (cached) numba cache,
each measured in a fresh interpreter.

The pairs are counted by a numba loop over the neighbour list after the timing: the numpy form
(``x[rows] - x[idx]`` over every list entry) made temporaries of ~100 B per list entry, 6.9 GB
at 10^6 particles, more than the simulation itself.

Usage:  python benchmarks/sph_step.py [--sizes 1e4 1e5] [--steps 20]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from numba import njit

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def make_scene(n_target: float):
    from sph_server.base.scene import scene_from_dict

    side = int(round(n_target ** (1 / 3)))
    dx = 1e-5
    L = side * dx
    w = 3 * dx
    return scene_from_dict({
        "name": f"bench_{side}", "dim": 3, "end_time": 1.0,
        "material": str(ROOT / "scenes" / "materials" / "iron_constant_k.toml"),
        "physics": {"fluid": True, "heat_conduction": True, "gravity": True},
        "fluid": {"c0": 50.0},
        "solver": {"dx": dx, "h_over_dx": 1.3, "kernel": "wendland_c2"},
        "box": [
            {"kind": "fluid", "lower": [0, 0, 0], "upper": [L, L, L], "temperature": 2000.0},
            {"kind": "wall", "lower": [-w, -w, -w], "upper": [1.5 * L + w, L + w, 1.2 * L],
             "cut_lower": [0, 0, 0], "cut_upper": [1.5 * L, L, 2 * L], "temperature": 2000.0,
             "heat": "adiabatic"},
        ],
    }), side


@njit(cache=True)
def count_pairs(x, nbr_start, nbr_idx, radius, dest):
    """Neighbour-list entries closer than ``radius`` whose destination row has ``dest`` set."""
    n, dim = x.shape
    r2max = radius * radius
    count = 0
    for i in range(n):
        if not dest[i]:
            continue
        for kk in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[kk]
            r2 = 0.0
            for d in range(dim):
                dd = x[i, d] - x[j, d]
                r2 += dd * dd
            if r2 < r2max:
                count += 1
    return count


def peak_rss_bytes() -> int:
    """The process's peak resident set size so far (bytes; Linux reports KiB)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def bench(n_target: float, steps: int) -> dict:
    from sph_server.base.neighbours import build_cell_list
    from sph_server.solver.simulation import Simulation

    scene, side = make_scene(n_target)
    t0 = time.perf_counter()
    sim = Simulation.from_scene(scene)
    t_setup = time.perf_counter() - t0
    n = sim.particles.n
    radius = sim.support + sim.skin
    t0 = time.perf_counter()
    for _ in range(3):
        build_cell_list(sim.particles.x, radius)
    t_build = (time.perf_counter() - t0) / 3
    sim.step()  # warm
    builds0, t0 = sim.stats.neighbour_builds, time.perf_counter()
    for _ in range(steps):
        sim.step()
    t_step = (time.perf_counter() - t0) / steps
    builds = sim.stats.neighbour_builds - builds0
    s = sim.nbr_start
    pairs = count_pairs(sim.particles.x, s, sim.nbr_idx, sim.support, sim.mobile)  # fluid dest.
    from benchmarks.weld_step import held_bytes, step_temporaries

    held = held_bytes(sim)
    temporaries = step_temporaries(sim, steps=2)
    return {"n_particles": n, "n_fluid": side ** 3, "steps": steps,
            "time_per_step_s": t_step, "interactions_per_s": pairs / t_step,
            "neighbours_per_particle": pairs / side ** 3, "list_entries": int(s[-1]),
            "neighbour_build_s": t_build, "builds_during_steps": builds,
            "particle_steps_per_s": n / t_step, "setup_s": t_setup,
            "us_per_particle_step": t_step / n * 1e6,
            "held_B_per_particle": held / n, "step_temporaries_B_per_particle": temporaries / n,
            "peak_rss_B": peak_rss_bytes()}


def compile_time(cache_dir: str) -> float:
    """Seconds for scene set-up + first step of a tiny 3D case in a fresh interpreter."""
    code = ("import time; t=time.perf_counter(); import sys; sys.path.insert(0, %r);"
            "from benchmarks.sph_step import make_scene; from sph_server.solver.simulation import Simulation;"
            "s=Simulation.from_scene(make_scene(1000)[0]); s.step(); print(time.perf_counter()-t)"
            % str(ROOT))
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         cwd=ROOT, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", nargs="+", type=float, default=[1e4, 1e5])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--no-compile", action="store_true", help="skip the compile-time runs")
    args = ap.parse_args(argv)
    import numba

    result = {"threads": numba.get_num_threads(), "threading_layer": None, "runs": []}
    if not args.no_compile:
        with tempfile.TemporaryDirectory() as cache:
            result["compile_cold_s"] = compile_time(cache)
            result["compile_cached_s"] = compile_time(cache)
    for n in args.sizes:
        r = bench(n, args.steps)
        result["runs"].append(r)
        print(f"N={r['n_particles']:>8d} ({r['n_fluid']} fluid): {r['time_per_step_s']*1e3:8.1f} ms/step, "
              f"{r['interactions_per_s']/1e6:6.1f} M interactions/s, "
              f"{r['neighbours_per_particle']:.1f} nbrs, build {r['neighbour_build_s']*1e3:.1f} ms, "
              f"{r['builds_during_steps']} builds in {r['steps']} steps, "
              f"{r['us_per_particle_step']:.3f} us/particle-step, memory {r['held_B_per_particle']:.0f} "
              f"B/particle held + {r['step_temporaries_B_per_particle']:.0f} B step temporaries, "
              f"peak RSS {r['peak_rss_B']/2**20:.0f} MiB", flush=True)
    try:
        result["threading_layer"] = numba.threading_layer()
    except ValueError:  # no parallel kernel has run yet: no layer was chosen
        result["threading_layer"] = None
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
