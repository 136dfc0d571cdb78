"""Where a resumed weld's time goes: the whole exchange loop profiled, then the bare step.

Resumes a weld from a run folder's checkpoint (a copy; ``--resume``), first one unmeasured
window of ``--warm`` simulated seconds (every cached numba kernel loaded; a fresh copy is
then resumed again), then the runner's own loop (``sph_server.run.loop.Run.run``) from the
checkpoint to ``--end`` with the ray tracer called in-process
(``tests.direct_exchange.DirectExchange``: in a real ``keyhole run`` it is a separate process,
and the server waits for it at every exchange, ``exchange_wait_s``). Timed, in wall and CPU
time of the process (``time.process_time``, one thread):

* the loop's parts by method: surface detection + reconstruction (``Run.surface``), the trace
  (``DirectExchange.exchange``), the new window's sources (``deposit_sources``), the keyhole
  measurement, the SPH steps (``Run._advance``), the window's end (frames, checkpoints,
  progress), and the rest (Python of the loop); inside them (``nested_wall_cpu_calls``)
  every call of ``heat_sources.deposit`` through ``LaserHeating`` (the window's sources and
  the re-deposits after builds);
* inside the steps, with ``--profile`` (cProfile, CPU time), the cumulative CPU of named
  functions (``PARTS``) and the 30 largest by own time;
* steps, neighbour builds, rate evaluations (and ``reuse_rates``' heat replacements), exchanges
  and the dt limit that governed the measured steps;
* then the *bare* step (``Simulation.step`` with the scene's built-in terms only, no
  registered term, no heat source, as ``benchmarks/weld_step.py``) for ``--bare-steps``
  steps from the state at the checkpoint, same process, right after: with its builds, and
  (``bare_nobuild``) the same count of steps with the list's expiry switched off (each step
  one evaluation and no build: the step's floor).

Usage::

    python benchmarks/weld_profile.py --resume RUN_FOLDER --scene SCENE --end T_END
        [--warm 1e-6] [--bare-steps 40] [--profile] [--json OUT] [--work DIR]
        [--solver KEY=VALUE ...]

``--solver KEY=VALUE`` sets a ``[solver]`` key in the scene copy (TOML value, e.g.
``reuse_rates=true``, ``neighbour_check='"pairs"'``); the resumed checkpoint must accept it.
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
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

#: part name -> (file suffix, function name): cumulative CPU of these in the profile
PARTS = {
    "step (all)": ("solver/step.py", "step"),
    "evaluate (all terms)": ("solver/simulation.py", "_evaluate"),
    "advance (step + after-step terms)": ("solver/simulation.py", "advance"),
    "fluid_rates (pair loop)": ("fluid/wcsph.py", "fluid_rates"),
    "neighbour build (_rebuild_neighbours)": ("solver/simulation.py", "_rebuild_neighbours"),
    "list expiry check (_list_expires)": ("solver/step.py", "_list_expires"),
    "dt limits (time_step_limits)": ("solver/step.py", "time_step_limits"),
    "laser after_step (re-deposit)": ("terms/laser_heating.py", "after_step"),
    "heat_sources.deposit": ("heat/heat_sources.py", "deposit"),
    "conduction term (add_rates)": ("terms/conduction.py", "add_rates"),
    "conduction before_rebuild": ("terms/conduction.py", "before_rebuild"),
    "same_support": ("heat/conduction_cache.py", "same_support"),
    "thermal fields (_thermal)": ("solver/simulation.py", "_thermal"),
    "symmetry ghosts refresh": ("base/symmetry.py", "refresh"),
    "surface motion stop": ("run/surface.py", "motion_stop"),
}


def _cum(stats: pstats.Stats, suffix: str, name: str) -> tuple[float, int]:
    """(cumulative s, calls) summed over the profile's functions ``name`` in a file ending in
    ``suffix`` (recursive calls counted once, as pstats does)."""
    cum, calls = 0.0, 0
    for (file, _, func), (cc, nc, tt, ct, callers) in stats.stats.items():
        if func == name and file.replace(os.sep, "/").endswith(suffix):
            cum += ct
            calls += nc
    return cum, calls


def _resume(args, work: Path, end: float):
    """A fresh copy of the run folder, resumed with the scene cut at ``end``."""
    from benchmarks.bitwise import _scene_copy
    from sph_server.base.scene import load_scene
    from sph_server.run.runner import CoupledRun

    work.mkdir(parents=True)
    scene_path = _scene_copy(f"{args.scene}@{end}", work)
    for kv in args.solver or []:
        key, _, value = kv.partition("=")
        text, k = re.subn(r"(?m)^\[solver\]\s*$", f"[solver]\n{key} = {value}",
                          scene_path.read_text())
        if k != 1:
            raise SystemExit(f"{args.scene}: no single [solver] section to set {key} in")
        scene_path.write_text(text)
    scene = load_scene(scene_path)
    shutil.copytree(args.resume, work / "out",
                    ignore=shutil.ignore_patterns("surfaces", "frames", "*.png"))
    return scene, CoupledRun(scene, work / "out", resume=True)


def _timed(obj, name, acc, key):
    """Replace obj.name by a wrapper adding its wall and CPU time to acc[key]."""
    f = getattr(obj, name)
    acc.setdefault(key, [0.0, 0.0, 0])

    def wrapped(*a, **k):
        w, c = time.perf_counter(), time.process_time()
        try:
            return f(*a, **k)
        finally:
            r = acc[key]
            r[0] += time.perf_counter() - w
            r[1] += time.process_time() - c
            r[2] += 1

    setattr(obj, name, wrapped)


def measure(args, work: Path):
    import numba

    import sph_server.run.loop as run_loop
    from benchmarks.weld_step import count_evaluations
    from tests.direct_exchange import DirectExchange

    numba.set_num_threads(1)
    run_loop.choose_threads = lambda n, own=0.0: numba.set_num_threads(1)
    if args.warm > 0:
        with np.load(Path(args.resume) / "checkpoint.npz") as z:
            t_ck = float(z["scalars"][0])
        _, warm = _resume(args, work / "warm", t_ck + args.warm)
        warm.run(DirectExchange(warm))
        del warm
    scene, run = _resume(args, work / "run", args.end)
    sim = run.sim
    state0 = {k: np.copy(v) for k, v in sim.state().items()}
    t0, n0 = sim.t, sim.particles.n
    tracer = DirectExchange(run)
    acc: dict = {}
    _timed(run, "surface", acc, "surface detection + reconstruction")
    _timed(tracer, "exchange", acc, "trace (in-process tracer)")
    _timed(run.heating, "deposit_sources", acc, "new window's sources (deposit_sources)")
    _timed(run, "_measure", acc, "keyhole measurement")
    _timed(run, "_advance", acc, "SPH steps (_advance)")
    _timed(run, "_end_window", acc, "window end (frames, checkpoints)")
    import sph_server.terms.laser_heating as laser_heating

    nested: dict = {}  # inside the parts above: not summed into them again
    _timed(laser_heating, "deposit", nested, "heat-source deposits (window + re-deposits)")
    count = count_evaluations(sim)
    prof = cProfile.Profile(time.process_time) if args.profile else None
    finish = run._finish
    fin = {}

    def finish_unmeasured():
        if prof is not None:
            prof.disable()
        fin["wall"], fin["cpu"] = time.perf_counter() - w0, time.process_time() - c0
        fin["steps"], fin["n"] = sim.stats.steps, sim.particles.n
        fin["parts"] = {k: list(v) for k, v in acc.items()}
        fin["nested"] = {k: list(v) for k, v in nested.items()}
        return finish()

    run._finish = finish_unmeasured
    s0, b0, k0 = sim.stats.steps, sim.stats.neighbour_builds, run.k
    g0 = dict(sim.stats.governing)
    if prof is not None:
        prof.enable()
    w0, c0 = time.perf_counter(), time.process_time()
    run.run(tracer)
    steps = fin["steps"] - s0
    ps = steps * 0.5 * (n0 + fin["n"])
    res = {"resume": str(args.resume), "scene": args.scene, "t_start_s": t0, "t_end_s": sim.t,
           "particles": n0, "ghosts": sim.ghosts.n_ghost if sim.ghosts is not None else 0,
           "steps": steps, "builds": sim.stats.neighbour_builds - b0,
           "evaluations": count["n"], "heat_replacements": count["replaced"],
           "exchanges": run.k - k0, "loop_wall_s": fin["wall"], "loop_cpu_s": fin["cpu"],
           "loop_wall_us_per_particle_step": fin["wall"] / ps * 1e6,
           "loop_cpu_us_per_particle_step": fin["cpu"] / ps * 1e6,
           "governing": {k: v - g0.get(k, 0) for k, v in sim.stats.governing.items()
                         if v - g0.get(k, 0)},
           "solver_keys": args.solver or [],
           "parts_wall_cpu_calls": fin["parts"]}
    rest_w = fin["wall"] - sum(v[0] for v in fin["parts"].values())
    rest_c = fin["cpu"] - sum(v[1] for v in fin["parts"].values())
    res["parts_wall_cpu_calls"]["rest of the loop"] = [rest_w, rest_c, 0]
    res["nested_wall_cpu_calls"] = fin["nested"]
    res["builds_per_step"] = res["builds"] / max(steps, 1)
    res["evaluations_per_step"] = res["evaluations"] / max(steps, 1)
    res["dt_mean_s"] = (sim.t - t0) / max(steps, 1)
    if prof is not None:
        st = pstats.Stats(prof)
        res["profile_cpu_s"] = {name: _cum(st, *where) for name, where in PARTS.items()}
        if args.profile_out:
            st.dump_stats(args.profile_out)
    res["bare"] = bare(scene, state0, args.bare_steps, builds=True)
    res["bare_nobuild"] = bare(scene, state0, args.bare_steps, builds=False)
    res["load_avg_1min"] = os.getloadavg()[0]
    return res, prof


def bare(scene, state, steps: int, builds: bool) -> dict:
    """The bare step from ``state``: ``steps`` steps, timed; ``builds=False``: the list's
    expiry check returns False (the state drifts past the skin in few steps; for timing
    only)."""
    from sph_server.solver.simulation import Simulation

    sim = Simulation.from_state(scene, state)
    sim.heat_source_on = False
    sim.particles.q_source[:] = 0.0
    sim.step()  # the saved rates were evaluated with the terms: start clean
    if not builds:
        sim._list_expires = lambda dt: False
    n0, b0 = sim.particles.n, sim.stats.neighbour_builds
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        sim.step()
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return {"steps": steps, "builds": sim.stats.neighbour_builds - b0, "particles": n0,
            "wall_us_per_particle_step": wall / (steps * n0) * 1e6,
            "cpu_us_per_particle_step": cpu / (steps * n0) * 1e6}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--resume", type=Path, required=True, help="run folder with a checkpoint")
    ap.add_argument("--scene", required=True, help="that run's scene file")
    ap.add_argument("--end", type=float, required=True, help="simulated time to stop at, s")
    ap.add_argument("--warm", type=float, default=1e-6,
                    help="unmeasured window first, simulated s (0: none)")
    ap.add_argument("--bare-steps", type=int, default=40)
    ap.add_argument("--profile", action="store_true", help="cProfile (CPU time) of the loop")
    ap.add_argument("--profile-out", help="write the pstats file here")
    ap.add_argument("--solver", action="append", metavar="KEY=VALUE",
                    help="set a [solver] key in the scene copy (repeatable)")
    ap.add_argument("--json", help="write the numbers here")
    ap.add_argument("--work", type=Path, help="folder for the run copies (default: a temp dir)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="keyhole-weldprof-", dir=args.work) as tmp:
        res, prof = measure(args, Path(tmp))
    print(json.dumps(res, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    if prof is not None:
        pstats.Stats(prof).sort_stats("tottime").print_stats(35)
    return 0


if __name__ == "__main__":
    sys.exit(main())
