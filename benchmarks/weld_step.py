"""The weld step against the bare SPH step: one process, the same particles, a ratio.

Runs a coupled weld scene (default ``scenes/quick_spot_weld.toml`` cut to ``--end``) through
the runner's own exchange loop (``sph_server.run.runner.CoupledRun``) with the ray tracer called
in-process (``tests.direct_exchange.DirectExchange``: the client's code, no sockets), and
times the SPH side of every exchange interval after ``--warm`` s of simulated time: the steps with
all the weld's physics (phase change, evaporation, recoil, surface tension, heating limit,
re-deposits of the sources, rebuilds). At the first measured exchange the simulation state is
saved; after the weld, the *bare* step — ``Simulation.step`` with the scene's built-in terms only
(fluid + heat conduction + gravity, as ``benchmarks/sph_step.py``), no registered term and no heat
source — is timed from that same state, same particles, same neighbour list. Reported:

* µs per particle-step of the weld (SPH side of the exchange loop: ``CoupledRun._advance``) and of
  the bare step, and their ratio (the target of issue 16 is <= 1.3);
* the whole loop (with surface detection, reconstruction and tracing) per particle-step;
* both as wall time and as CPU time of the process (``time.process_time``): on a shared machine
  the wall time of one thread varies with the load, its CPU time much less (with several
  threads the CPU time also counts their waiting, so there the wall time is the measure);
* rate evaluations per step (``Simulation._evaluate`` calls / steps), neighbour builds and which
  dt limit governed the measured steps (``governing_measured``: limit name -> steps);
* memory per particle: the bytes of every numpy array the simulation and its terms hold
  (state, scratch, neighbour list) / n, and the peak of the temporaries one step allocates
  (``tracemalloc``, which numpy reports to) / n.

Usage::

    python benchmarks/weld_step.py [--scene scenes/quick_spot_weld.toml] [--end 1e-4]
        [--warm 2.5e-5] [--bare-steps 200] [--threads 1] [--profile] [--resume RUN_FOLDER]
        [--norm-pass] [--neighbour-check pairs] [--reuse-rates]

``--resume`` starts from a run folder's checkpoint (copied; the run itself is not touched) and
measures from there to ``--end``: the late, fast-moving melt of a long run rather than its
first 25 µs. With a cold numba cache (a fresh tree) the kernels are then compiled inside the
measured steps (their first call): run it once before, or pass a ``--warm`` past the
checkpoint's time. ``--norm-pass``: the
normalisation after a build in a pass of its own (``Conduction.norm_in_pairs = False``).
``--neighbour-check`` and ``--reuse-rates`` set ``[solver] neighbour_check`` and
``reuse_rates = true`` in the scene copy; ``heat_replacements`` counts the partial evaluations
of the latter (``Simulation._replace_heat_sources``), not in ``evaluations_per_step``.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import re
import shutil
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))



def count_evaluations(sim) -> dict:
    """Wrap ``sim._evaluate`` so that every rate evaluation is counted: returns the counter
    ``{"n": evaluations so far, "replaced": replacements of the heat sources' part}`` (the
    evaluations per step of the tables; ``[solver] reuse_rates``' partial ones,
    ``Simulation._replace_heat_sources``, apart)."""
    evaluate = sim._evaluate
    replace = sim._replace_heat_sources
    count = {"n": 0, "replaced": 0}

    def counted(*a, **k):
        count["n"] += 1
        return evaluate(*a, **k)

    def replaced():
        count["replaced"] += 1
        return replace()

    sim._evaluate = counted
    sim._replace_heat_sources = replaced
    return count

def array_bytes(*objs) -> int:
    """Bytes of the distinct numpy arrays held as attributes of ``objs``, in tuples, lists and
    dicts there, and one object deeper (a term's helper such as the conduction's static rows);
    views count once."""
    seen, total = set(), 0

    def add(v, depth):
        nonlocal total
        if isinstance(v, np.ndarray):
            base = v if v.base is None else v.base
            if isinstance(base, np.ndarray) and id(base) not in seen:
                seen.add(id(base))
                total += base.nbytes
        elif isinstance(v, (tuple, list)):
            for w in v:
                add(w, depth)
        elif isinstance(v, dict):  # the particle store
            for w in v.values():
                add(w, depth)
        elif depth > 0 and hasattr(v, "__dict__") and not isinstance(v, type):
            for w in vars(v).values():
                add(w, depth - 1)

    for obj in objs:
        for v in vars(obj).values():
            add(v, 1)
    return total


def held_bytes(sim) -> int:
    """Bytes of the arrays of a simulation, its particles and its registered terms."""
    return array_bytes(sim, sim.particles, *sim.terms)


def step_temporaries(sim, steps: int = 3) -> int:
    """Peak bytes allocated (and not yet freed) while ``steps`` steps run (tracemalloc)."""
    tracemalloc.start()
    tracemalloc.reset_peak()
    base = tracemalloc.get_traced_memory()[0]
    for _ in range(steps):
        sim.step()
    peak = tracemalloc.get_traced_memory()[1] - base
    tracemalloc.stop()
    return peak


def run_weld(scene_path: Path, out: Path, warm: float, profile: bool, resume: Path | None = None):
    from sph_server.run.runner import CoupledRun
    from sph_server.base.scene import load_scene

    scene = load_scene(scene_path)
    if resume is not None:  # a copy of the run's folder, without its surfaces
        shutil.copytree(resume, out, ignore=shutil.ignore_patterns("surfaces"))
    run = CoupledRun(scene, out, resume=resume is not None)
    warm = max(warm, run.sim.t)
    from tests.direct_exchange import DirectExchange

    tracer = DirectExchange(run)
    sim = run.sim
    rec = {"advance_s": 0.0, "advance_cpu_s": 0.0, "particle_steps": 0, "steps": 0, "evaluations": 0, "builds": 0,
           "replaced": 0, "state": None, "t_state": None, "n_state": None, "governing": {}}
    count = count_evaluations(sim)
    advance = run._advance
    # CPU time of the process: on a loaded machine the wall time also counts the waits
    prof = cProfile.Profile(time.process_time) if profile else None

    def timed(t_next, **kw):
        if sim.t < warm * (1 - 1e-9):
            return advance(t_next, **kw)
        if rec["state"] is None:
            rec["state"] = {k: np.copy(v) for k, v in sim.state().items()}
            rec["t_state"], rec["n_state"] = sim.t, sim.particles.n
            rec["loop_t0"] = time.perf_counter()
            rec["trace_s0"] = tracer.trace_s
        s0, e0, b0, n0 = sim.stats.steps, count["n"], sim.stats.neighbour_builds, sim.particles.n
        q0 = count["replaced"]
        g0 = dict(sim.stats.governing)
        if prof is not None:
            prof.enable()
        t0, c0 = time.perf_counter(), time.process_time()
        advance(t_next, **kw)
        rec["advance_s"] += time.perf_counter() - t0
        rec["advance_cpu_s"] += time.process_time() - c0
        if prof is not None:
            prof.disable()
        ds = sim.stats.steps - s0
        rec["steps"] += ds
        rec["particle_steps"] += ds * 0.5 * (n0 + sim.particles.n)
        rec["evaluations"] += count["n"] - e0
        rec["replaced"] += count["replaced"] - q0
        rec["builds"] += sim.stats.neighbour_builds - b0
        for name, count_ in sim.stats.governing.items():
            rec["governing"][name] = rec["governing"].get(name, 0) + count_ - g0.get(name, 0)
        rec["loop_s"] = time.perf_counter() - rec["loop_t0"]
        rec["loop_trace_s"] = tracer.trace_s - rec["trace_s0"]

    run._advance = timed
    extra_fields = run._extra_fields

    def real_rows_only():
        # with symmetry planes the recoil's arrays have a row per ghost too: the frame
        # writer takes the real rows (run.loop writes them all, and meshio refuses)
        extra = extra_fields()
        return None if extra is None else {k: v[: sim.n_real] for k, v in extra.items()}

    run._extra_fields = real_rows_only
    summary = run.run(tracer)
    rec["held_bytes"] = held_bytes(sim)
    rec["nbr_bytes"] = sim._nbr_buffer.nbytes + sim.nbr_start.nbytes
    rec["n_final"] = sim.particles.n
    rec["summary"] = summary
    rec["profile"] = prof
    rec["sim"] = sim
    return scene, rec


def bare_step(scene, state: dict, steps: int):
    from sph_server.solver.simulation import Simulation

    sim = Simulation.from_state(scene, state)
    sim.heat_source_on = False
    sim.particles.q_source[:] = 0.0
    sim.step()  # the rates of the saved state were evaluated with the terms: start clean
    n0, b0 = sim.particles.n, sim.stats.neighbour_builds
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        sim.step()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    sim.bench_builds = sim.stats.neighbour_builds - b0
    return sim, wall / (steps * n0), cpu / (steps * n0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="scenes/quick_spot_weld.toml")
    ap.add_argument("--end", type=float, default=1e-4, help="cut the scene at this time, s")
    ap.add_argument("--warm", type=float, default=2.5e-5,
                    help="simulated time before measuring (compilation, first melt), s")
    ap.add_argument("--bare-steps", type=int, default=200)
    ap.add_argument("--threads", type=int, default=0,
                    help="numba threads (0: as the runner chooses by particle count)")
    ap.add_argument("--profile", action="store_true", help="cProfile of the measured weld steps")
    ap.add_argument("--resume", type=Path,
                    help="start from this run folder's checkpoint (a copy; --end is then the "
                         "simulated time to stop at, past the checkpoint's; --warm counts from 0)")
    ap.add_argument("--json", help="write the numbers here")
    ap.add_argument("--norm-pass", action="store_true",
                    help="after a build, the normalisation in a pass of its own (as before "
                         "the pairs' pass took it: Conduction.norm_in_pairs = False)")
    ap.add_argument("--neighbour-check", choices=("fastest", "pairs"),
                    help="set [solver] neighbour_check in the scene copy (default: the scene's)")
    ap.add_argument("--reuse-rates", action="store_true",
                    help="set [solver] reuse_rates = true in the scene copy (default: the scene's)")
    ap.add_argument("--surface-radius", type=float,
                    help="sph_server.run.surface.BeamSurface.list_radius: the surface queries "
                         "that walk the neighbour list take only pairs within this factor of 2h "
                         "(default: every list entry)")
    args = ap.parse_args(argv)
    import numba

    from benchmarks.bitwise import _scene_copy

    if args.threads:
        import sph_server.run.loop as run_loop

        run_loop.choose_threads = lambda n, own=0.0: numba.set_num_threads(args.threads)
    if args.surface_radius is not None:
        from sph_server.run.surface import BeamSurface

        BeamSurface.list_radius = args.surface_radius
    if args.norm_pass:
        from sph_server.terms.conduction import Conduction

        Conduction.norm_in_pairs = False
    with tempfile.TemporaryDirectory(prefix="keyhole-weldstep-") as tmp:
        tmp = Path(tmp)
        scene_path = _scene_copy(f"{args.scene}@{args.end}", tmp)
        for key, value in (("neighbour_check", f'"{args.neighbour_check}"' if args.neighbour_check else None),
                           ("reuse_rates", "true" if args.reuse_rates else None)):
            if value is None:
                continue
            text, k = re.subn(r"(?m)^\[solver\]\s*$", f"[solver]\n{key} = {value}",
                              scene_path.read_text())
            if k != 1:
                raise SystemExit(f"{args.scene}: no single [solver] section to set {key} in")
            scene_path.write_text(text)
        t0 = time.perf_counter()
        scene, rec = run_weld(scene_path, tmp / "out", args.warm, args.profile, args.resume)
        weld_wall = time.perf_counter() - t0
        if rec["state"] is None:
            raise SystemExit(f"--warm {args.warm} is not before --end {args.end}")
        threads = numba.get_num_threads()
        temp_weld = step_temporaries(rec["sim"])
        bare, bare_ps, bare_cpu = bare_step(scene, rec["state"], args.bare_steps)
        temp_bare = step_temporaries(bare)
    weld_ps = rec["advance_s"] / rec["particle_steps"]
    weld_cpu = rec["advance_cpu_s"] / rec["particle_steps"]
    loop_ps = rec["loop_s"] / rec["particle_steps"]
    n = rec["n_final"]
    res = {
        "scene": args.scene, "end_s": args.end, "norm_pass": args.norm_pass,
        "neighbour_check": rec["sim"].neighbour_check, "reuse_rates": rec["sim"].reuse_rates,
        "heat_replacements": rec.get("replaced", 0), "surface_radius": args.surface_radius, "warm_s": args.warm, "threads": threads,
        "particles": rec["n_state"], "weld_steps": rec["steps"],
        "weld_us_per_particle_step": weld_ps * 1e6,
        "loop_us_per_particle_step": loop_ps * 1e6,
        "loop_trace_s": rec["loop_trace_s"],
        "bare_us_per_particle_step": bare_ps * 1e6,
        "ratio_weld_over_bare": weld_ps / bare_ps,
        "weld_cpu_us_per_particle_step": weld_cpu * 1e6,
        "bare_cpu_us_per_particle_step": bare_cpu * 1e6,
        "cpu_ratio_weld_over_bare": weld_cpu / bare_cpu,
        "load_avg_1min": os.getloadavg()[0],
        "evaluations_per_step": rec["evaluations"] / rec["steps"],
        "neighbour_builds": rec["builds"],
        "bare_steps": args.bare_steps, "bare_neighbour_builds": bare.bench_builds,
        "weld_held_B_per_particle": rec["held_bytes"] / n,
        "weld_step_temporaries_B_per_particle": temp_weld / n,
        "weld_neighbour_list_B_per_particle": rec["nbr_bytes"] / n,
        "bare_held_B_per_particle": held_bytes(bare) / bare.particles.n,
        "bare_step_temporaries_B_per_particle": temp_bare / bare.particles.n,
        "weld_wall_s": weld_wall,
        "governing": dict(rec["sim"].stats.governing),
        "governing_measured": rec["governing"],
        "depth_m": rec["summary"]["keyhole"][-1]["depth_m"],
        "absorbed_J": rec["summary"]["energy"]["absorbed_J"],
    }
    print(f"{args.scene} to {args.end:g} s, {rec['n_state']} particles, {threads} thread(s): "
          f"weld {res['weld_us_per_particle_step']:.3f} us/particle-step over {rec['steps']} steps "
          f"({res['evaluations_per_step']:.3f} evaluations/step, {rec['builds']} builds), "
          f"bare {res['bare_us_per_particle_step']:.3f} us, "
          f"ratio {res['ratio_weld_over_bare']:.2f}; CPU {res['weld_cpu_us_per_particle_step']:.3f} / "
          f"{res['bare_cpu_us_per_particle_step']:.3f} us, ratio {res['cpu_ratio_weld_over_bare']:.2f}; "
          f"load {res['load_avg_1min']:.1f}; whole loop {res['loop_us_per_particle_step']:.3f} us; "
          f"memory {res['weld_held_B_per_particle']:.0f} B/particle held + "
          f"{res['weld_step_temporaries_B_per_particle']:.0f} B temporaries per step "
          f"(bare {res['bare_held_B_per_particle']:.0f} + {res['bare_step_temporaries_B_per_particle']:.0f})")
    print(json.dumps(res, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    if rec["profile"] is not None:
        pstats.Stats(rec["profile"]).sort_stats("tottime").print_stats(25)
    return 0


if __name__ == "__main__":
    sys.exit(main())
