"""A switch of the solver on and off in blocks of one weld run: its cost, back to back.

Resumes a weld from a run folder's checkpoint (a copy; ``--resume``), traces the surface once
(the window the resumed run begins) and then advances the SPH side in blocks of ``--block``
simulated seconds, the switch set alternately to its two values (``--switch``; the first block
with the switch's old value). The switch must not change the results (a bit-for-bit speed-up:
``benchmarks/bitwise.py`` checks that), so both halves step the same run; the alternation
spreads the load of a shared machine and the slow drift of the state over both. Reported per
value: CPU time of the process (``time.process_time``) and wall time per particle-step, steps,
neighbour builds and rate evaluations, and their ratio.

Switches:

* ``norm_in_pairs`` — ``sph_server.terms.conduction.Conduction.norm_in_pairs``: after a
  build, the Laplacian normalisation in the pass that lists the rigid pairs (True) or in a
  pass of its own (False, before);
* ``whole_lists`` — ``Conduction.whole_lists``: after a build, a row whose whole list is its
  old row's, renumbered, with none of its particles changed, is found carried without the
  walk over its entries within 2h (True), or every row walked (False, before);
* ``after_build`` — both;
* ``neighbour_check`` — ``Simulation.neighbour_check`` (``[solver] neighbour_check``):
  ``"fastest"`` (old) or ``"pairs"`` (new), when the list is rebuilt. Not a bit-for-bit
  change: the builds come at other steps (``bit_for_bit`` then says how the states differ).
* ``reuse_rates`` — ``Simulation.reuse_rates`` (``[solver] reuse_rates``): false (old) or
  true (new): the rates kept through a build, only the heat sources' part replaced after a
  re-deposit. Not bit for bit (the steps after a build or re-deposit start from other
  rates); ``heat_replacements`` counts the partial evaluations.

``carried_at_builds``: ``Conduction.carried`` (planes, normalisations and pair lists carried
across the last build of a block, of n rows) after every block with a build.

``--sequential``: the window once with the old value and once, from the same checkpoint, with
the new one (back to back in one process; ``--new-first``: the new one first), and the two
final states compared bit for bit (``bit_for_bit``, ``arrays_that_differ``). ``--only-new``: every block with the new value
(with ``--profile``, a profile of the new code alone).

Alternating blocks hold different builds and evaluations (the state decides them), so over a
short window their per-particle-step costs differ by more than the switch does (46 steps:
16.9 against 13.3 µs for a change worth 3 % in ``--sequential``); use ``--sequential`` for the
number, the alternation for a profile of both.

Usage::

    python benchmarks/weld_ab.py --resume RUN_FOLDER --scene SCENE --end T_END
        [--block 2.5e-7] [--switch norm_in_pairs] [--sequential | --only-new] [--json OUT]
        [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


#: switch name -> the Conduction attributes it sets (all to the same value)
SWITCHES = {"norm_in_pairs": ("norm_in_pairs",), "whole_lists": ("whole_lists",),
            "after_build": ("norm_in_pairs", "whole_lists")}


def _switch(name):
    """(setter(value, sim), old value, new value) of a switch."""
    if name == "neighbour_check":
        def set_check(value, sim):
            sim.neighbour_check = value

        return set_check, "fastest", "pairs"
    if name == "reuse_rates":
        def set_reuse(value, sim):
            sim.reuse_rates = value

        return set_reuse, False, True
    if name not in SWITCHES:
        raise SystemExit(f"--switch {name!r}: known switches are "
                         f"{sorted(SWITCHES) + ['neighbour_check', 'reuse_rates']}")
    from sph_server.terms.conduction import Conduction

    def set_(value, sim):
        for attr in SWITCHES[name]:
            setattr(Conduction, attr, value)

    return set_, False, True


def _same(a, b) -> bool:
    """a and b hold the same bits (arrays: bytes, shape and dtype; other values: ==)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    return a == b


def _state_summary(sim) -> dict:
    """A few physical numbers of the state (where two runs' builds differ, their arrays are
    in other orders): particles, liquid ones, the enthalpy held sum m h (J), the lowest
    liquid particle (m) and the fastest speed (m/s)."""
    from sph_server.base.particles import PHASE_LIQUID

    p = sim._real
    n = p.n
    liq = p.phase[:n] == PHASE_LIQUID
    return {"particles": int(n), "liquid": int(np.count_nonzero(liq)),
            "enthalpy_J": float(np.sum(p.m[:n] * p.h[:n])),
            "lowest_liquid_z_m": float(p.x[:n, 2][liq].min()) if liq.any() else None,
            "max_speed_m_s": float(np.sqrt((p.v[:n] ** 2).sum(axis=1)).max())}


def _checkpoint_time(run_folder) -> float:
    """Simulated time (s) of a run folder's checkpoint."""
    with np.load(Path(run_folder) / "checkpoint.npz") as z:
        return float(z["scalars"][0])


def _record_builds(sim) -> list:
    """At every build of a displacement check (not the forced ones) record what set it: for
    ``"pairs"`` the three largest bounds d_i of the check (m), each with the row's distance to
    the nearest symmetry plane (m), phase, speed (m/s) and its own gap (m, -1: none); for
    ``"fastest"`` the bound since the build and the step's (m)."""
    why = []
    build = sim._rebuild_neighbours
    expires = sim._list_expires
    last = {}

    def check(dt):
        out = expires(dt)
        if out:
            last["dt"] = dt
        return out

    def rebuild():
        dt = last.pop("dt", None)
        if dt is not None and sim.nbr_start is not None:
            rec = {"t": sim.t, "check": sim.neighbour_check, "skin_m": sim.skin}
            if sim.neighbour_check == "pairs" and sim._ref_d is not None:
                d = sim._ref_d
                top = np.argsort(d)[::-1][:3]
                p = sim._real
                axes = list(sim._ref_planes)
                rec["top"] = [{"d_m": float(d[i]),
                               "plane_m": float(np.abs(p.x[i, axes]).min()) if axes else None,
                               "phase": int(p.phase[i]), "far": float(sim._ref_far[i]),
                               "speed": float(np.linalg.norm(p.v[i]))} for i in top]
            else:
                rec["bound_m"] = sim._disp_bound
                rec["step_bound_m"] = sim._motion_bound(dt)
            why.append(rec)
        return build()

    sim._list_expires = check
    sim._rebuild_neighbours = rebuild
    return why


def _resumed_window(args, tmp, schedule, prof):
    """Resume the run in a fresh copy and advance it to ``args.end`` in blocks, the switch
    set to ``schedule(k)`` for block k; returns (per-value totals, carried, sim)."""
    import numba

    import sph_server.run.loop as run_loop
    from benchmarks.bitwise import _scene_copy
    from benchmarks.weld_step import count_evaluations
    from sph_server.base.scene import load_scene
    from sph_server.run.runner import CoupledRun
    from tests.direct_exchange import DirectExchange

    run_loop.choose_threads = lambda n, own=0.0: numba.set_num_threads(1)
    set_, old, new = _switch(args.switch)
    tmp.mkdir()
    scene = load_scene(_scene_copy(f"{args.scene}@{args.end}", tmp))
    shutil.copytree(args.resume, tmp / "out", ignore=shutil.ignore_patterns("surfaces"))
    run = CoupledRun(scene, tmp / "out", resume=True)
    sim = run.sim
    t_k, _ = run._window()
    run._begin_window(DirectExchange(run), t_k)  # this window's heat sources
    count = count_evaluations(sim)
    tot = {v: {"cpu_s": 0.0, "wall_s": 0.0, "particle_steps": 0.0, "steps": 0, "builds": 0,
               "evaluations": 0, "heat_replacements": 0, "blocks": 0} for v in (old, new)}
    why = _record_builds(sim) if getattr(args, "why", False) else None
    cond = sim.term("conduction")
    carried = []  # (planes, normalisations, pair lists carried, rows) after each block
    t0_sim, k = sim.t, 0
    while sim.t < args.end * (1 - 1e-12):
        value = schedule(k)
        set_(value, sim)
        t_next = min(sim.t + args.block, args.end)
        s0, b0, e0, n0 = sim.stats.steps, sim.stats.neighbour_builds, count["n"], sim.particles.n
        q0 = count["replaced"]
        w0, c0 = time.perf_counter(), time.process_time()
        if prof is not None:
            prof.enable()
        run._advance(t_next)
        if prof is not None:
            prof.disable()
        r = tot[value]
        r["cpu_s"] += time.process_time() - c0
        r["wall_s"] += time.perf_counter() - w0
        ds = sim.stats.steps - s0
        r["steps"] += ds
        r["particle_steps"] += ds * 0.5 * (n0 + sim.particles.n)
        r["builds"] += sim.stats.neighbour_builds - b0
        r["evaluations"] += count["n"] - e0
        r["heat_replacements"] += count["replaced"] - q0
        r["blocks"] += 1
        if cond is not None and sim.stats.neighbour_builds != b0:
            carried.append(list(cond.carried))
        k += 1
    set_(new, sim)
    if why is not None:
        tot["builds_why"] = why
    return tot, carried, sim, t0_sim


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--resume", type=Path, required=True, help="run folder with a checkpoint")
    ap.add_argument("--scene", required=True, help="that run's scene file")
    ap.add_argument("--end", type=float, required=True, help="simulated time to stop at, s")
    ap.add_argument("--block", type=float, default=2.5e-7, help="simulated s per block")
    ap.add_argument("--switch", default="norm_in_pairs")
    ap.add_argument("--sequential", action="store_true",
                    help="instead of alternating blocks: the window with the old value, then "
                         "again from the checkpoint with the new one, and their final states "
                         "compared bit for bit")
    ap.add_argument("--new-first", action="store_true",
                    help="with --sequential: the window with the new value first, then the old "
                         "(the order's share in the difference)")
    ap.add_argument("--only-new", action="store_true",
                    help="every block with the new value (a profile of the new code alone)")
    ap.add_argument("--json", help="write the numbers here")
    ap.add_argument("--profile", action="store_true",
                    help="cProfile (CPU time) of the blocks, both values together")
    ap.add_argument("--warm", action="store_true",
                    help="first advance one block from the checkpoint with the old value, not "
                         "counted (the process's first window loads every cached kernel)")
    ap.add_argument("--why", action="store_true",
                    help="record what set each build (builds_why; see _record_builds)")
    args = ap.parse_args(argv)
    _, old, new = _switch(args.switch)
    prof = cProfile.Profile(time.process_time) if args.profile else None
    res = {"switch": args.switch, "resume": str(args.resume), "t_end_s": args.end,
           "mode": "sequential" if args.sequential else "alternating"}
    with tempfile.TemporaryDirectory(prefix="keyhole-weldab-") as tmp:
        tmp = Path(tmp)
        if args.warm:
            import copy

            warm = copy.copy(args)
            warm.end = _checkpoint_time(args.resume) + args.block
            warm.why = False
            _resumed_window(warm, tmp / "warm", lambda k: old, None)
            res["warm_block_s"] = args.block
        if args.sequential:
            runs = {}
            for value in ((new, old) if args.new_first else (old, new)):
                tot_v, carried_v, sim_v, t0 = _resumed_window(args, tmp / str(value),
                                                              lambda k, v=value: v, prof)
                runs[value] = (tot_v, carried_v, {k: v.copy() for k, v in sim_v.state().items()},
                               _state_summary(sim_v), sim_v if value == new else None)
                del sim_v  # the old run's simulation is not kept
            tot_old, _, state_old, res["state_old"], _ = runs[old]
            tot_new, carried, state_new, res["state_new"], sim = runs[new]
            res["order"] = "new first" if args.new_first else "old first"
            differ = [k for k in set(state_old) | set(state_new)
                      if k not in state_old or k not in state_new
                      or not _same(state_old[k], state_new[k])]
            res["bit_for_bit"] = not differ
            res["arrays_that_differ"] = differ
            tot = {old: tot_old[old], new: tot_new[new]}
            tot_why = {"builds_why": {old: tot_old.get("builds_why"), new: tot_new.get("builds_why")}}
        else:
            tot_why = {}
            tot, carried, sim, t0 = _resumed_window(
                args, tmp / "ab", (lambda k: new) if args.only_new else
                (lambda k: old if k % 2 == 0 else new), prof)
    res.update({"t_start_s": t0, "particles": sim.particles.n,
                "load_avg_1min": os.getloadavg()[0], "carried_at_builds": carried})
    for key in ("builds_why",):
        if key in tot_why:
            res[key] = tot_why[key]
    for v in (old, new):
        r = tot[v]
        ps = max(r["particle_steps"], 1.0)
        r["cpu_us_per_particle_step"] = r["cpu_s"] / ps * 1e6
        r["wall_us_per_particle_step"] = r["wall_s"] / ps * 1e6
        res[f"{args.switch}={v}"] = r
    a, b = res[f"{args.switch}={old}"], res[f"{args.switch}={new}"]
    if a["steps"] and b["steps"]:
        res["cpu_ratio_new_over_old"] = (b["cpu_us_per_particle_step"]
                                         / a["cpu_us_per_particle_step"])
    print(json.dumps(res, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    if prof is not None:
        pstats.Stats(prof).sort_stats("tottime").print_stats(30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
