"""keyhole beside PySPH 1.0b2 on the same 3D dam break (SPHERIC Test 2) at the same particle count.

PySPH runs its own example ``pysph.examples.dam_break_3d`` (WCSPH, Wendland C2 --
PySPH's ``WendlandQuintic`` -- h/dx = 1.3, EPEC integrator, Tait EOS with Hughes-Graham
wall correction, Monaghan AV alpha = 0.25, c0 = 10 sqrt(2 g 0.55)) in a subprocess through the
python of a separate virtual environment, so the project never imports PySPH.  keyhole runs
in-process on a scene from :func:`sph_server.base.scene.scene_from_dict` with the same dx, the same
fluid lattice counts (so the same number of fluid particles), the same tank (3.22 x 1.0 m, open
top, two wall layers like PySPH's lattice points at 0 and -dx) and the same obstacle, Wendland C2,
h/dx = 1.3, rho0 = 1000, the same c0 and alpha; fluid only (no heat), gravity on.

PySPH's dt damping over its first 50 steps is switched off (``--n-damp 0``) so that both start
from their full CFL step (0.25 h / c0 on both sides, PySPH with an extra 1/1.1); this changes
PySPH's dt, not its cost per step.

Timing: both sides take one untimed warm-up step, then time ``--steps`` steps; PySPH's set-up
(code generation + Cython/C compile, or loading the cached build) and the initial acceleration
are reported apart as ``setup_s``.  keyhole's step reuses its neighbour list within the skin
(no build happens in these few steps from rest); a second keyhole timing forces a neighbour
build before every step (``refresh_neighbours``, which also makes the step evaluate its rates
twice), the same work pattern as PySPH's, which updates its neighbours at every stage.  A PySPH EPEC step evaluates the rates twice (and updates
its neighbour structure twice); a keyhole step evaluates them once, so the per-step ratio and
the per-evaluation ratio are both printed, and the simulated time per wall second as well.

Usage:  python benchmarks/pysph_compare.py [--dx 0.04] [--steps 30] [--threads 1 2]
            [--pysph-python /tmp/pysph-venv/bin/python] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

G = 9.81
RHO0 = 1000.0
ALPHA = 0.25
HDX = 1.3
FLUID = (1.228, 1.0, 0.55)            # m: column length (x), width (y), height (z)
TANK = (3.22, 1.0, 1.0)               # m: container length, width, height
OBSTACLE = (2.5, 0.0, 0.16, 0.4, 0.161)  # centre x, centre y, length, width, height (m)
C0 = 10.0 * math.sqrt(2.0 * G * FLUID[2])

# Runs inside the PySPH venv.  argv: dx steps openmp(0/1) outdir
PYSPH_DRIVER = r"""
import json, sys, time
t_import = time.perf_counter()
from pysph.examples.dam_break_3d import DamBreak3D
dx, steps, omp, out = float(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "1", sys.argv[4]
argv = ["--dx", str(dx), "--disable-output", "--max-steps", str(steps + 1), "-q", "--n-damp", "0",
        "-d", out] + (["--openmp"] if omp else ["--no-openmp"])
app = DamBreak3D()
t0 = time.perf_counter()
app.setup(argv)
stamps, sim_t = [], []
app.solver.add_post_step_callback(lambda s: (stamps.append(time.perf_counter()), sim_t.append(s.t)))
t1 = time.perf_counter()
app.solver.solve(False)
counts = {pa.name: pa.get_number_of_particles() for pa in app.particles}
timed = len(stamps) - 1
print("PYSPH_RESULT " + json.dumps({
    "setup_s": t1 - t0, "first_step_s": stamps[0] - t1, "counts": counts,
    "steps": timed, "time_per_step_s": (stamps[-1] - stamps[0]) / timed,
    "sim_time_s": sim_t[-1] - sim_t[0], "openmp": omp,
    "dt_s": app.solver.dt, "import_s": t0 - t_import}))
"""


def pysph_fluid_counts(dx: float) -> tuple[int, int, int]:
    """Fluid lattice counts (nx, ny, nz) exactly as ``DamBreak3DGeometry.create_particles``
    selects them (lattice from -dx in steps of dx, 0 < x <= L, |y| < W/2, 0 < z <= H)."""
    eps = 0.1 * dx
    gx = np.mgrid[-dx:TANK[0] + dx + eps:dx]
    gy = np.mgrid[-0.5 * TANK[1] - dx:0.5 * TANK[1] + dx + eps:dx]
    gz = np.mgrid[-dx:TANK[2] + dx + eps:dx]
    nx = int(np.count_nonzero((gx > 0) & (gx <= FLUID[0])))
    ny = int(np.count_nonzero((gy > -0.5 * FLUID[1]) & (gy < 0.5 * FLUID[1])))
    nz = int(np.count_nonzero((gz > 0) & (gz <= FLUID[2])))
    return nx, ny, nz


def keyhole_scene(dx: float, wall_layers: int):
    """The dam break as a keyhole scene: fluid block with PySPH's lattice counts, open tank,
    obstacle; all lengths in m."""
    from sph_server.base.scene import scene_from_dict

    nx, ny, nz = pysph_fluid_counts(dx)
    w = wall_layers * dx
    lx = round(TANK[0] / dx) * dx          # interior length on the lattice
    hw = 0.5 * ny * dx                     # the fluid fills the width, like PySPH's
    ocx, ocy, ol, ow, oh = OBSTACLE
    return scene_from_dict({
        "name": f"dam_break_3d_dx{dx:g}", "dim": 3, "end_time": 10.0,
        "physics": {"fluid": True, "gravity": True, "artificial_viscosity": True},
        "fluid": {"rho0": RHO0, "c0": C0, "alpha": ALPHA, "g": G},
        "solver": {"dx": dx, "h_over_dx": HDX, "kernel": "wendland_c2"},
        "box": [
            {"name": "column", "kind": "fluid", "lower": [0.0, -hw, 0.0],
             "upper": [nx * dx, hw, nz * dx]},
            {"name": "tank", "kind": "wall", "lower": [-w, -hw - w, -w],
             "upper": [lx + w, hw + w, TANK[2]],
             "cut_lower": [0.0, -hw, 0.0], "cut_upper": [lx, hw, 2 * TANK[2]]},
            {"name": "obstacle", "kind": "wall", "lower": [ocx - ol / 2, ocy - ow / 2, 0.0],
             "upper": [ocx + ol / 2, ocy + ow / 2, oh]},
        ],
    }), (nx, ny, nz)


def run_keyhole(dx: float, steps: int, threads: int, wall_layers: int) -> dict:
    import numba

    from sph_server.solver.simulation import Simulation

    numba.set_num_threads(threads)
    scene, _ = keyhole_scene(dx, wall_layers)
    t0 = time.perf_counter()
    sim = Simulation.from_scene(scene)
    sim.step()  # warm-up (compile from the numba cache, first neighbour build)
    t_setup = time.perf_counter() - t0
    fluid = int(np.count_nonzero(sim.mobile.view(bool)))
    builds0, t_sim0, t0 = sim.stats.neighbour_builds, sim.t, time.perf_counter()
    for _ in range(steps):
        sim.step()
    t_step = (time.perf_counter() - t0) / steps
    builds, sim_time = sim.stats.neighbour_builds - builds0, sim.t - t_sim0
    t0 = time.perf_counter()
    for _ in range(steps):  # worst case: a neighbour build and two rate evaluations per step
        sim.refresh_neighbours()
        sim.step()
    t_rebuild = (time.perf_counter() - t0) / steps
    return {"threads": threads, "n_particles": sim.particles.n, "n_fluid": fluid,
            "steps": steps, "time_per_step_s": t_step, "setup_s": t_setup,
            "sim_time_s": sim_time, "dt_s": sim.dt,
            "neighbour_builds": builds, "time_per_step_rebuild_s": t_rebuild}


def run_pysph(python: str, dx: float, steps: int, openmp: bool, threads: int) -> dict:
    with tempfile.TemporaryDirectory() as out:
        env = dict(os.environ, OMP_NUM_THREADS=str(threads))
        proc = subprocess.run([python, "-c", PYSPH_DRIVER, str(dx), str(steps),
                               "1" if openmp else "0", out],
                              env=env, capture_output=True, text=True, cwd=out)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("PYSPH_RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"PySPH run failed (rc {proc.returncode}) with {python}:\n"
                           f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    r = json.loads(lines[-1][len("PYSPH_RESULT "):])
    r["n_particles"] = sum(r["counts"].values())
    r["n_fluid"] = r["counts"]["fluid"]
    r["threads"] = threads if openmp else 1
    return r


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dx", type=float, default=0.04, help="particle spacing, m")
    ap.add_argument("--steps", type=int, default=30, help="timed steps (after one warm-up)")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2],
                    help="thread counts: keyhole numba threads; PySPH OpenMP off for 1, on for >1")
    ap.add_argument("--wall-layers", type=int, default=2,
                    help="keyhole wall layers (PySPH's lattice gives 2: at 0 and -dx)")
    ap.add_argument("--pysph-python", default="/tmp/pysph-venv/bin/python",
                    help="python of the virtual environment where pysph==1.0b2 is installed")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args(argv)
    if not os.path.exists(args.pysph_python):
        ap.error(f"--pysph-python {args.pysph_python} does not exist; create it with "
                 "python3 -m venv /tmp/pysph-venv && /tmp/pysph-venv/bin/pip install pysph==1.0b2")

    result = {"dx": args.dx, "load_average_start": os.getloadavg(), "cpus": os.cpu_count(),
              "runs": []}
    print(f"load average at start: {result['load_average_start']}, dx = {args.dx} m, "
          f"fluid lattice {pysph_fluid_counts(args.dx)}", flush=True)
    for threads in args.threads:
        p = run_pysph(args.pysph_python, args.dx, args.steps, threads > 1, threads)
        k = run_keyhole(args.dx, args.steps, threads, args.wall_layers)
        ratio = k["time_per_step_s"] / p["time_per_step_s"]
        ratio_rebuild = k["time_per_step_rebuild_s"] / p["time_per_step_s"]
        speed = (k["sim_time_s"] / (k["time_per_step_s"] * k["steps"])) / (
            p["sim_time_s"] / (p["time_per_step_s"] * p["steps"]))
        run = {"threads": threads, "pysph": p, "keyhole": k, "ratio_per_step": ratio,
               "ratio_per_step_rebuild_every_step": ratio_rebuild,
               "ratio_per_evaluation": k["time_per_step_s"] / (p["time_per_step_s"] / 2),
               "simulated_time_per_wall_s_keyhole_over_pysph": speed}
        result["runs"].append(run)
        print(f"threads={threads}: PySPH {p['n_fluid']} fluid / {p['n_particles']} total, "
              f"{p['steps']} steps, {p['time_per_step_s']*1e3:.1f} ms/step "
              f"(setup {p['setup_s']:.1f} s, dt {p['dt_s']:.2e} s, OpenMP {p['openmp']}); "
              f"keyhole {k['n_fluid']} fluid / {k['n_particles']} total, {k['steps']} steps, "
              f"{k['time_per_step_s']*1e3:.1f} ms/step (dt {k['dt_s']:.2e} s, "
              f"{k['neighbour_builds']} builds; {k['time_per_step_rebuild_s']*1e3:.1f} ms/step with a "
              f"build before every step); keyhole/PySPH per step {ratio:.2f} (with builds "
              f"{ratio_rebuild:.2f}), per rate "
              f"evaluation {run['ratio_per_evaluation']:.2f}; simulated time per wall second "
              f"keyhole/PySPH {speed:.2f}", flush=True)
    result["load_average_end"] = os.getloadavg()
    print(json.dumps(result, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
