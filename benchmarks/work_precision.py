"""Error against run time (work–precision) for keyhole's solver, ray tracer and coupling.

    python benchmarks/work_precision.py                    # every part, writes the docs
    python benchmarks/work_precision.py --quick            # a fast subset of every part
    python benchmarks/work_precision.py --part heat --res 80      # one row of one table

Parts (``--part``, repeatable; default all):

- ``heat``: 2D Gaussian pulse, heat conduction only, relative L2 error after the width has
  grown by √2 (``tests/sph/test_heat_conduction.py::_gaussian_error``, h/dx = 2) against
  particles across the box (``--res`` = 20 … 160) and wall time.
- ``stefan``: one-phase Neumann melting front through the coupled runner
  (``tests/physics/test_stefan_sph.py::stefan_front``, ``scenes/stefan_1d.toml``), mean
  relative front error for t ≥ 0.5 ms against dx (``--res`` in µm) and wall time.
- ``conduction``: heat conduction at free surfaces and held walls (issue 13), the
  ``[solver] conduction`` sums ``corrected`` (default) and ``cleary_monaghan`` (the old one)
  side by side, with a second-order finite-volume solution on the same lattice beside them
  (``tests/physics/test_conduction_boundaries.py``): (a) surface temperature next to the axis
  of a Gaussian beam on an insulated half-space (3D, w/dx = 5, 6.67, 10; the flux through
  each particle's face and the midpoint flux; the sums' truncation on polynomials; h/dx
  1.1-1.5 at w/dx = 5), (b) max error of a
  hot block under the free surface (2D, a/dx = 5, 10, 20), (c) the Stefan front from a held
  wall (dx = 20, 10, 5 µm).
- ``rays``: absorbed power of a Gaussian beam on a plate, RMS error over seeds against rays,
  random vs Sobol (``benchmarks/raytrace.py::work_precision``).
- ``recoil``: recoil pressure against Δt, paper eq. 4 vs the increment form
  (``benchmarks/recoil_dt.py::case_intensity``, iron, dx = 10 µm).
- ``coupling``: the exchange interval (``--res`` in ms: 0.4, 0.2, 0.1, 0.05) against a
  0.025 ms reference on ``benchmarks/scenes/coupling_interval.toml``, the ray tracer called
  in-process (no sockets): absorbed energy, enthalpy gain, melted particles, keyhole depth at
  the end.
- ``coupling_quick``: the same intervals on a quick spot weld
  (``benchmarks/scenes/coupling_quick.toml``, iron at dx = 40 µm: fluid, recoil, 11 250
  particles) against a 0.025 ms reference: keyhole depth at every 0.1 ms, absorbed energy, enthalpy gain.
  ``--source-follow none`` runs it with the paper's fixed per-particle sources.
- ``heating``: the heating limit ``[solver] heating_fraction`` (``--res``: 0.4, 0.2, 0.1, 0.05)
  on ``scenes/quick_spot_weld.toml`` cut to ``--end`` ms (default 0.2) against the 0.05 run,
  ray tracer in-process, plus the default fraction with another ray seed (the Monte-Carlo
  noise floor): absorbed energy, enthalpy gain, melted particles, keyhole depth.

Results are merged into ``docs/figures/work_precision.json`` (one entry per part, so a part
can be rerun alone); ``docs/work_precision.md`` and ``docs/figures/wp_*.png`` are rewritten
from it every time. Every table row names the command that reproduces it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for _p in (ROOT, ROOT / "benchmarks"):
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))

DOCS = ROOT / "docs"
FIG = DOCS / "figures"
STORE = FIG / "work_precision.json"
COUPLING_SCENE = ROOT / "benchmarks" / "scenes" / "coupling_interval.toml"
QUICK_SCENE = ROOT / "benchmarks" / "scenes" / "coupling_quick.toml"
CMD = "python benchmarks/work_precision.py"

HEAT_RES = (20, 40, 80, 160)
HEAT_RES_QUICK = (20, 40, 80)
STEFAN_RES = (20.0, 10.0, 5.0)           # µm
STEFAN_RES_QUICK = (20.0, 10.0)
COUPLING_RES = (0.4, 0.2, 0.1, 0.05)     # ms
COUPLING_RES_QUICK = (0.4, 0.1)
COUPLING_REF = 0.025                      # ms
WELD_SCENE = ROOT / "scenes" / "quick_spot_weld.toml"
HEATING_RES = (0.4, 0.2, 0.1, 0.05)       # solver.heating_fraction
HEATING_RES_QUICK = (0.4, 0.1)
HEATING_REF = 0.05
HEATING_END_MS = 0.2


def _machine():
    return {"cpus": len(os.sched_getaffinity(0)), "load_avg_1min": round(os.getloadavg()[0], 2),
            "python": platform.python_version(), "processor": platform.machine()}


def _order(res, err):
    """Least-squares slope of log err against log res (sign: err ∝ res^slope)."""
    res, err = np.asarray(res, float), np.asarray(err, float)
    ok = err > 0
    if ok.sum() < 2:
        return math.nan
    return float(np.polyfit(np.log(res[ok]), np.log(err[ok]), 1)[0])


# ------------------------------------------------------------------------------------ parts
def part_heat(res):
    from tests.sph.test_heat_conduction import _gaussian_error

    _gaussian_error(2, 10)  # compile / load the numba cache outside the timings
    rows = []
    for n in res:
        t0 = time.perf_counter()
        err, sim = _gaussian_error(2, int(n))
        wall = time.perf_counter() - t0
        rows.append({"n_across": int(n), "dx_m": 1e-3 / n, "particles": int(sim.particles.n),
                     "steps": int(sim.stats.steps), "rel_l2_error": float(err), "wall_s": wall,
                     "command": f"{CMD} --part heat --res {n}"})
        print(f"heat: {n} across, {sim.particles.n} particles, {sim.stats.steps} steps, "
              f"error {err:.3e}, {wall:.2f} s", flush=True)
    return rows


def part_stefan(res_um):
    from tests.physics.test_stefan_sph import stefan_front

    stefan_front(4e-5, end_time=2e-4)  # compile / cache load
    rows = []
    for d in res_um:
        r = stefan_front(d * 1e-6)
        rows.append({"dx_um": float(d), "particles": r.particles, "steps": r.steps,
                     "mean_front_error": r.mean_error(), "X_end_m": float(r.X[-1]),
                     "X_exact_end_m": float(r.X_exact[-1]), "T_liquid_error": r.T_liquid_error,
                     "wall_s": r.wall_s, "lambda": r.lam,
                     "t_s": r.t.tolist(), "X_m": r.X.tolist(), "X_exact_m": r.X_exact.tolist(),
                     "command": f"{CMD} --part stefan --res {d:g}"})
        print(f"stefan: dx {d:g} um, {r.particles} particles, {r.steps} steps, front error "
              f"{r.mean_error():.2%}, {r.wall_s:.1f} s", flush=True)
    return rows


CONDUCTION_MODES = ("cleary_monaghan", "corrected")
BEAM_RES = (5.0, 20.0 / 3.0, 10.0)        # w/dx
BLOCK_RES = (5, 10, 20)                   # a/dx


BEAM_FLUXES = ("face", "point")          # the beam's deposit (test_conduction_boundaries.beam_flux)
BEAM_H_SCAN = (1.1, 1.3, 1.5)            # h/dx of the w/dx = 5 beam, corrected sum, face flux


def part_conduction(quick=False):
    from tests.physics.test_conduction_boundaries import (fv_gaussian_beam, fv_hot_block,
                                                          sph_gaussian_beam, sph_hot_block,
                                                          sph_laplacian_moments,
                                                          sph_uniform_flux_column, BEAM_W)
    from tests.physics.test_stefan_sph import stefan_front

    rows = []
    for mode in CONDUCTION_MODES:
        rows.append({"case": "moments", "conduction": mode, "moments": sph_laplacian_moments(mode)})
    trunc = rows[-1]["moments"]["x4"][2] / 24.0   # the corrected sum's bulk C dx^2 grad^4
    for wdx in BEAM_RES[:2] if quick else BEAM_RES:
        for flux in BEAM_FLUXES:
            t0 = time.perf_counter()
            fv = fv_gaussian_beam(wdx, flux=flux)
            fv_s = time.perf_counter() - t0
            fv_k = fv_gaussian_beam(wdx, flux=flux, truncation=trunc)
            for mode in CONDUCTION_MODES:
                err, wall, n, sim = sph_gaussian_beam(wdx, mode, flux=flux)
                rows.append({"case": "beam", "res": wdx, "flux": flux, "conduction": mode,
                             "particles": n, "steps": sim.stats.steps, "error": err,
                             "fv_error": fv, "fv_s": fv_s, "fv_trunc_error": fv_k,
                             "truncation": trunc, "wall_s": wall})
                print(f"conduction beam w/dx {wdx:.2f} {flux} flux {mode}: {err:+.2%} (FV {fv:+.2%},"
                      f" FV with the SPH truncation {fv_k:+.2%}), {wall:.1f} s", flush=True)
    for mode in CONDUCTION_MODES:
        top, second = sph_uniform_flux_column(BEAM_W / 5.0, mode)
        rows.append({"case": "column", "res": 5.0, "conduction": mode, "error": top,
                     "error_second": second})
        print(f"conduction uniform-flux column dx = w/5 {mode}: top {top:+.3%}, second "
              f"{second:+.3%}", flush=True)
    for hdx in BEAM_H_SCAN[::2] if quick else BEAM_H_SCAN:
        err, wall, n, sim = sph_gaussian_beam(5.0, "corrected", flux="face", h_over_dx=hdx)
        rows.append({"case": "beam_h", "res": 5.0, "h_over_dx": hdx, "conduction": "corrected",
                     "flux": "face", "particles": n, "error": err, "wall_s": wall})
        print(f"conduction beam w/dx 5 h/dx {hdx:g}: {err:+.2%}, {wall:.1f} s", flush=True)
    for nb in BLOCK_RES[:2] if quick else BLOCK_RES:
        t0 = time.perf_counter()
        fv_all, fv_top = fv_hot_block(nb)
        fv_s = time.perf_counter() - t0
        for mode in CONDUCTION_MODES:
            e_all, e_top, wall, n = sph_hot_block(nb, mode)
            rows.append({"case": "block", "res": nb, "conduction": mode, "particles": n,
                         "error": e_all, "error_top": e_top, "fv_error": fv_all,
                         "fv_error_top": fv_top, "fv_s": fv_s, "wall_s": wall})
            print(f"conduction block a/dx {nb} {mode}: {e_all:.3%} (FV {fv_all:.3%}), {wall:.1f} s",
                  flush=True)
    for d in STEFAN_RES_QUICK if quick else STEFAN_RES:
        for mode in CONDUCTION_MODES:
            r = stefan_front(d * 1e-6, conduction=mode)
            rows.append({"case": "stefan", "res": d, "conduction": mode, "particles": r.particles,
                         "steps": r.steps, "error": r.mean_error(),
                         "T_liquid_error": r.T_liquid_error, "wall_s": r.wall_s})
            print(f"conduction stefan dx {d:g} um {mode}: {r.mean_error():.2%}, {r.wall_s:.1f} s",
                  flush=True)
    for r in rows:
        r["command"] = f"{CMD} --part conduction" + (" --quick" if quick else "")
    return rows


def _markdown_conduction(s):
    r = s["rows"]
    L = ["## Heat conduction at free surfaces and held walls",
         "",
         "Issue 13: `[solver] conduction = \"corrected\"` (default: mirror-image terms at free "
         "surfaces with the flux weight f, held walls showing the free field extrapolated "
         "through their value, pairs normalised by the second kernel moment; "
         "`sph_server/heat/heat_conduction.py`) against `\"cleary_monaghan\"` (the plain truncated "
         "sum, the solver before), and a second-order finite-volume solution on the same lattice "
         "(7/5-point fluxes, Heun steps of 0.1 dx²/α). Constant-property iron (k = 50 W/(m K), "
         "α = 7.65e-6 m²/s), h = 1.3 dx, Wendland C2. Cases and exact solutions: "
         "`tests/physics/test_conduction_boundaries.py` (coarse versions run in the default "
         f"tests). Command: `{r[0]['command']}`. Load {s['machine']['load_avg_1min']}; "
         f"the part took {s['part_wall_s']:.0f} s.",
         ""]

    def order(case, mode, key="error"):
        sel = [x for x in r if x["case"] == case and x["conduction"] == mode]
        return -_order([x["res"] for x in sel], [abs(x[key]) for x in sel])

    beams = [x for x in r if x["case"] == "beam"]
    L += ["**(a) Gaussian beam on an insulated half-space** (P = 5 W, w = 100 µm, "
          "t = w²/(4α) = 0.33 ms; box 6w × 6w × 3w): relative error of T − T0 of the four "
          "particles next to the axis against the exact T at their (r, z) "
          "(√2 P/(π^1.5 k w) arctan(√(8αt)/w) at the centre). Flux *face*: each top particle "
          "takes the power through its own dx × dx face of the surface (the exact integral of "
          "the Gaussian, as the ray tracer deposits power absorbed on an area); *point*: the "
          "midpoint value q(x_i, y_i) dx² (the rows before). *FV + SPH truncation*: the FV "
          "solution with its Laplacian's fourth-order error replaced by the SPH sum's "
          f"(C dx² ∇⁴T, C = {beams[0]['truncation']:.4f} measured below, mixed derivatives "
          "included; `fv_gaussian_beam(..., truncation=C)`).",
          "",
          "| w/dx | flux | particles | steps | cleary_monaghan | wall [s] | corrected | wall [s] | FV | FV wall [s] | FV + SPH truncation |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    fluxes = [f for f in ("face", "point") if any(x["flux"] == f for x in beams)]
    for res in sorted({x["res"] for x in beams}):
        for flux in fluxes:
            a = {x["conduction"]: x for x in beams if x["res"] == res and x["flux"] == flux}
            o, c = a["cleary_monaghan"], a["corrected"]
            L.append(f"| {res:.2f} | {flux} | {c['particles']} | {c['steps']} | {o['error']:+.2%} | "
                     f"{o['wall_s']:.1f} | {c['error']:+.2%} | {c['wall_s']:.1f} | "
                     f"{c['fv_error']:+.2%} | {c['fv_s']:.1f} | {c['fv_trunc_error']:+.2%} |")

    def beam_order(mode, flux, key="error"):
        sel = [x for x in beams if x["conduction"] == mode and x["flux"] == flux]
        return -_order([x["res"] for x in sel], [abs(x[key]) for x in sel])

    L += ["", "Observed order: " + "; ".join(
        f"{flux} flux: cleary_monaghan {beam_order('cleary_monaghan', flux):.2f}, corrected "
        f"{beam_order('corrected', flux):.2f}" for flux in fluxes) + "."]
    hs = sorted((x for x in r if x["case"] == "beam_h"), key=lambda x: x["h_over_dx"])
    mom = {x["conduction"]: x["moments"] for x in r if x["case"] == "moments"}
    L += ["",
          "*Why the coarsest beam errs.* (1) The midpoint flux: at w/dx = 5 it puts 1.3 % more "
          "power into the particles next to the axis than crosses their faces (the Gaussian is "
          "concave there), which makes the surface about 0.9 % hotter in every method alike "
          "(table: point minus face). (2) What the corrected sum keeps with the exact face flux "
          "is the truncation error of the SPH second derivative in the bulk, not its surface: "
          "the table below applies the sums to polynomials with an insulated surface "
          "(`sph_laplacian_moments`, a lattice at h = 1.3 dx; entries dx² (L T − ∇²T)). In the "
          "top two layers the corrected sum takes x² as the bulk does (0.35 %) and has the "
          "bulk's fourth-order error on x⁴, x²y², x²z² (within 2.5 %); that error is an isotropic "
          f"C dx² ∇⁴T with C = {beams[0]['truncation']:.4f} (x⁴: 24 C, x²y²: 8 C), while the "
          "7-point FV stencil has dx²/12 Σ ∂⁴ and no mixed terms (x⁴: 2, x²y²: 0). Near a "
          "beam of w = 5 dx the mixed derivatives are large (the field falls off in depth and "
          "radius on the same scale), and the FV solution given the SPH truncation errs as much "
          "as the SPH sum does (column FV + SPH truncation; it is the larger by 0.6-0.9 %, "
          "where the fourth differences meet the surface). The error grows as h² at fixed dx "
          "(a least-squares line in h² meets h = 0 at "
          + (f"{np.polyfit([x['h_over_dx'] ** 2 for x in hs], [x['error'] for x in hs], 1)[1]:+.2%}"
             if len(hs) > 1 else "–") + "): "
          + ", ".join(f"h/dx = {x['h_over_dx']:g}: {x['error']:+.2%}" for x in hs)
          + " (w/dx = 5, face flux). The one surface-specific inconsistency left is in the "
          "normal second derivative of the top two layers (z², ±2.8 % of it, cancelling in "
          "pairs: energy moves between the two layers, none is made); a uniform flux into the "
          "whole surface of a column (`sph_uniform_flux_column`, no lateral structure, dx = "
          "w/5) gives the top and second layer " + ", ".join(
              f"{x['conduction']} {x['error']:+.2%} / {x['error_second']:+.2%}"
              for x in r if x["case"] == "column") + ". Removing the bulk term would need a higher-order (negative-lobed or "
          "two-kernel) Laplacian everywhere — a change of the bulk operator, not made here.",
          "",
          "| polynomial | corrected: top layer | second layer | bulk | cleary_monaghan: top layer | bulk | FV (7-point) |",
          "|---|---|---|---|---|---|---|"]
    fv_ref = {"x2": 0.0, "z2": 0.0, "x4": 2.0, "x2y2": 0.0, "x2z2": 0.0, "z4": 2.0}
    if mom:
        for name, v in mom["corrected"].items():
            o = mom["cleary_monaghan"][name]
            L.append(f"| {name} | {v[0]:+.4f} | {v[1]:+.4f} | {v[2]:+.4f} | {o[0]:+.4f} | "
                     f"{o[2]:+.4f} | {fv_ref[name]:+.1f} |")
    L += ["", "The plain sum's bulk misses the quadratics by its 2.1 % lattice bias (x2: −0.042; "
          "on x²z² and z⁴ that bias times the depth² cancels most of its truncation). The "
          "corrected sum costs more per step: mirror terms in the pair loop and, where particles "
          "move, the surface planes and the normalisation every rate evaluation (kept between "
          "evaluations while nothing moves); see docs/results.md for the step-time ratio.", ""]
    L += ["**(b) Hot block under the free surface** (2D, block |x| < a = 100 µm, 0 > z > −b = "
          "−100 µm at +100 K, body 800 × 400 µm, t = a²/(4α) = 0.33 ms): max |T − T_exact| / ΔT "
          "over the body (image method: erf solution of a block of height 2b).",
          "",
          "| a/dx | particles | cleary_monaghan | wall [s] | corrected | wall [s] | FV |",
          "|---|---|---|---|---|---|---|"]
    for res in sorted({x["res"] for x in r if x["case"] == "block"}):
        a = {x["conduction"]: x for x in r if x["case"] == "block" and x["res"] == res}
        o, c = a["cleary_monaghan"], a["corrected"]
        L.append(f"| {res:g} | {c['particles']} | {o['error']:.3%} | {o['wall_s']:.1f} | "
                 f"{c['error']:.3%} | {c['wall_s']:.1f} | {c['fv_error']:.3%} |")
    L += ["", f"Observed order: cleary_monaghan {order('block', 'cleary_monaghan'):.2f}, "
          f"corrected {order('block', 'corrected'):.2f}.", ""]
    L += ["**(c) Stefan front from a held wall** (`scenes/stefan_1d.toml`, the Stefan section "
          "above): mean front error for t ≥ 0.5 ms.",
          "",
          "| dx [µm] | particles | steps (corrected) | cleary_monaghan | liquid T err / ΔT | wall [s] | corrected | liquid T err / ΔT | wall [s] |",
          "|---|---|---|---|---|---|---|---|---|"]
    for res in sorted({x["res"] for x in r if x["case"] == "stefan"}, reverse=True):
        a = {x["conduction"]: x for x in r if x["case"] == "stefan" and x["res"] == res}
        o, c = a["cleary_monaghan"], a["corrected"]
        L.append(f"| {res:g} | {c['particles']} | {c['steps']} | {o['error']:.2%} | {o['T_liquid_error']:.2%} | "
                 f"{o['wall_s']:.1f} | {c['error']:.2%} | {c['T_liquid_error']:.2%} | {c['wall_s']:.1f} |")
    L += ["", f"Observed order (1/dx): cleary_monaghan {-_order([1 / x['res'] for x in r if x['case'] == 'stefan' and x['conduction'] == 'cleary_monaghan'], [x['error'] for x in r if x['case'] == 'stefan' and x['conduction'] == 'cleary_monaghan']):.2f}, "
          f"corrected {-_order([1 / x['res'] for x in r if x['case'] == 'stefan' and x['conduction'] == 'corrected'], [x['error'] for x in r if x['case'] == 'stefan' and x['conduction'] == 'corrected']):.2f}.", ""]
    return L


def part_rays(seeds):
    from raytrace import work_precision

    rows = work_precision(seeds=seeds)
    for r in rows:
        r["seeds"] = seeds
        r["command"] = f"{CMD} --part rays" + (" --quick" if seeds != 12 else "")
    return rows


def part_recoil():
    from recoil_dt import case_intensity

    from sph_server.base.materials import load_material

    rows = []
    for I, dt, N, p1, qratio, pmean, pinc, Tinc, unconv in case_intensity(load_material("iron"), 1e-5):
        rows.append({"I_W_m2": I, "dt_s": float(dt), "steps_in_range": int(N),
                     "p_first_eq4_Pa": _f(p1), "Q_ratio_eq4": _f(qratio), "p_mean_eq4_Pa": _f(pmean),
                     "p_increment_Pa": _f(pinc), "T_increment_K": _f(Tinc),
                     "share_unconverged": float(unconv), "command": f"{CMD} --part recoil"})
    return rows


def _f(x):
    x = float(x)
    return x if math.isfinite(x) else None


# The in-process tracer (no sockets) shared with the tests.
from tests.direct_exchange import DirectExchange  # noqa: E402


def coupled_run(interval_ms, seed=None, fluid=None, scene_path=COUPLING_SCENE, follow=None,
                end_s=None, heating_fraction=None):
    """Run the coupling scene with exchange interval ``interval_ms``; end-state measures.

    ``follow`` overrides ``coupling.source_follow`` ("beam" or "none"), ``end_s`` the end time,
    ``heating_fraction`` ``solver.heating_fraction``; ``interval_ms`` None keeps the scene's."""
    from sph_server.surface.keyhole_measures import measure_keyhole
    from sph_server.run.runner import CoupledRun
    from sph_server.base.scene import scene_from_dict

    doc = tomllib.loads(Path(scene_path).read_text())
    if interval_ms is None:
        interval_ms = doc["coupling"]["exchange_interval_s"] * 1e3
    doc["coupling"]["exchange_interval_s"] = interval_ms * 1e-3
    if heating_fraction is not None:
        doc["solver"]["heating_fraction"] = float(heating_fraction)
    if seed is not None:
        doc["laser"]["seed"] = int(seed)
    if fluid is not None:
        doc["physics"]["fluid"] = bool(fluid)
    if follow is not None:
        doc["coupling"]["source_follow"] = follow
    if end_s is not None:
        doc["end_time"] = float(end_s)
    doc.setdefault("output", {})["vtk"] = False
    scene = scene_from_dict(doc, str(scene_path))
    with tempfile.TemporaryDirectory() as out:
        run = CoupledRun(scene, out)
        ex = DirectExchange(run)
        t0 = time.perf_counter()
        s = run.run(ex, None)
        wall = time.perf_counter() - t0
        t_end = run.sim.t
        tri, _, _ = run.surface(t_end)
        beam = run.beam_at(t_end)
        km = measure_keyhole(tri, run.z0, np.array(beam["position"][:2]), run.spot_radius,
                             run.roi, run.sim.dx)
        p = run.sim.particles
        melted = int(np.sum(p.n_transitions > 0)) + int(s["particles_evaporated"])
    e = s["energy"]
    return {"interval_ms": interval_ms, "exchanges": s["exchanges"], "steps": s["steps"],
            "absorbed_J": e["absorbed_J"], "enthalpy_gain_J": e["enthalpy_gain_J"],
            "evaporated_J": e["evaporated_J"], "deposited_J": e["deposited_J"],
            "residual_rel": e["residual_rel"], "melted_particles": melted,
            "evaporated_particles": int(s["particles_evaporated"]),
            "depth_end_m": float(km.depth_m), "wall_s": wall, "trace_s": ex.trace_s,
            "keyhole": [{"t": k["t"], "depth_m": k["depth_m"]} for k in s["keyhole"]],
            "source_lost_J": e["source_lost_J"],
            "source_follow": scene.sections["coupling"].source_follow, "t_end_s": t_end,
            "heating_fraction": scene.solver.heating_fraction,
            "governing": s["stability"]["governing"],
            "seed": seed if seed is not None else doc["laser"].get("seed", 0)}


def _rel_diffs(rows, ref):
    """Each row's relative difference to the reference row, per end-state measure."""
    for r in rows:
        for key in ("absorbed_J", "enthalpy_gain_J", "melted_particles", "depth_end_m"):
            r[f"{key}_rel_diff"] = ((r[key] - ref[key]) / ref[key]) if ref[key] else None


def part_coupling(res_ms, seed=None, noise=True, fluid=None):
    """The reference (0.025 ms, scene seed) and each interval of ``res_ms`` (ray seed ``seed``,
    default the scene's); with ``noise``, the reference again with ray seed 1."""
    coupled_run(0.4, fluid=fluid)  # compile / cache load
    flag = " --fluid" if fluid else ""
    ref = coupled_run(COUPLING_REF, fluid=fluid)
    ref["command"] = f"{CMD} --part coupling --res {COUPLING_REF:g}{flag}"
    rows = [ref]
    runs = [(ms, seed) for ms in res_ms if not (ms == COUPLING_REF and seed is None)]
    if noise:
        runs.append((COUPLING_REF, 1))   # same interval, other ray seed: Monte-Carlo noise floor
    for ms, sd in runs:
        r = coupled_run(ms, seed=sd, fluid=fluid)
        r["command"] = (f"{CMD} --part coupling --res {ms:g}{flag}"
                        + (f" --coupling-seed {sd}" if sd is not None else ""))
        rows.append(r)
    _rel_diffs(rows, ref)
    for r in rows:
        print(f"coupling: {r['interval_ms']:g} ms seed {r['seed']}: absorbed {r['absorbed_J']:.4f} J, "
              f"gain {r['enthalpy_gain_J']:.4f} J, melted {r['melted_particles']}, depth "
              f"{r['depth_end_m'] * 1e6:.0f} um, {r['wall_s']:.1f} s", flush=True)
    return rows


def _depth_at(row, t):
    """Axial keyhole depth of ``row``'s surface at time t (the exchange or final surface
    measured closest to t), m."""
    k = min(row["keyhole"], key=lambda e: abs(e["t"] - t))
    return k["depth_m"] if abs(k["t"] - t) < 1e-9 else None


def part_coupling_quick(res_ms, follow=None, end_ms=None):
    """The quick scene at each interval of ``res_ms`` and the 0.025 ms reference."""
    flag = (f" --source-follow {follow}" if follow else "") + (f" --end {end_ms:g}" if end_ms else "")
    end_s = end_ms * 1e-3 if end_ms else None
    ref = coupled_run(COUPLING_REF, scene_path=QUICK_SCENE, follow=follow, end_s=end_s)
    ref["command"] = f"{CMD} --part coupling_quick --res {COUPLING_REF:g}{flag}"
    print(f"coupling_quick: reference {ref['wall_s']:.0f} s", flush=True)
    rows = [ref]
    for ms in res_ms:
        if ms == COUPLING_REF:
            continue
        r = coupled_run(ms, scene_path=QUICK_SCENE, follow=follow, end_s=end_s)
        r["command"] = f"{CMD} --part coupling_quick --res {ms:g}{flag}"
        rows.append(r)
    _rel_diffs(rows, ref)
    for r in rows:
        print(f"coupling_quick ({r['source_follow']}): {r['interval_ms']:g} ms: absorbed "
              f"{r['absorbed_J']:.4f} J, gain {r['enthalpy_gain_J']:.4f} J, depth "
              + ", ".join(f"{k['depth_m'] * 1e6:.0f}" for k in r["keyhole"])
              + f" um, {r['wall_s']:.0f} s", flush=True)
    return rows


def part_heating(fractions, end_ms=None):
    """The quick spot weld at each heating fraction, the reference and the noise run."""
    end_ms = end_ms or HEATING_END_MS
    flag = f" --end {end_ms:g}" if end_ms != HEATING_END_MS else ""
    rows = []
    for frac, seed in [(HEATING_REF, None)] + [(f, None) for f in fractions if f != HEATING_REF] \
            + [(0.1, 1)]:
        r = coupled_run(None, seed=seed, scene_path=WELD_SCENE, end_s=end_ms * 1e-3,
                        heating_fraction=frac)
        r["command"] = (f"{CMD} --part heating --res {frac:g}{flag}"
                        + (f" --coupling-seed {seed}" if seed is not None else ""))
        steps = sum(r["governing"].values())
        r["heating_governed"] = r["governing"].get("heating", 0) / steps if steps else 0.0
        rows.append(r)
        print(f"heating: fraction {frac:g} seed {r['seed']}: absorbed {r['absorbed_J']:.4f} J, "
              f"gain {r['enthalpy_gain_J']:.4f} J, melted {r['melted_particles']}, depth "
              + ", ".join(f"{k['depth_m'] * 1e6:.0f}" for k in r["keyhole"])
              + f" um, {r['steps']} steps ({r['heating_governed']:.0%} heating-governed), "
              f"{r['wall_s']:.0f} s", flush=True)
    _rel_diffs(rows, rows[0])
    return rows


def _markdown_heating(s):
    r = s["rows"]
    ref = r[0]
    times = [k["t"] for k in ref["keyhole"]][2::2]
    L = ["## Heating limit on the quick spot weld (`[solver] heating_fraction`)",
         "",
         "`scenes/quick_spot_weld.toml` (iron, 3 kW, 0.3 mm spot, dx = 50 µm, fluid, recoil, "
         f"surface tension, 9 200 particles) run to {ref['t_end_s'] * 1e3:g} ms at each "
         "heating fraction f (dt ≤ f · min(H_f, 100 K · c_s) / |dh/dt|max, "
         "`sph_server/heat/phase_change.py`), ray tracer in-process, against "
         f"f = {ref['heating_fraction']:g}; the last row is the default f with ray seed 1 "
         "instead of 0, i.e. the Monte-Carlo noise floor of every Δ. Depth: axial keyhole "
         "depth of the reconstructed surface at the exchange times. "
         f"Load {s['machine']['load_avg_1min']}.",
         "",
         "| f | seed | " + " | ".join(f"depth {t * 1e3:.3g} ms [µm]" for t in times)
         + " | absorbed [J] | Δ | enthalpy gain [J] | Δ | melted | Δ | steps | heating-governed "
         "| wall [s] | command |",
         "|---|---|" + "---|" * len(times) + "---|---|---|---|---|---|---|---|---|---|"]
    for x in r:
        ds = []
        for t in times:
            d = _depth_at(x, t)
            ds.append("–" if d is None else f"{d * 1e6:.0f}")
        L.append(f"| {x['heating_fraction']:g} | {x['seed']} | " + " | ".join(ds)
                 + f" | {x['absorbed_J']:.4f} | {_pct(x['absorbed_J_rel_diff'])} | "
                 f"{x['enthalpy_gain_J']:.4f} | {_pct(x['enthalpy_gain_J_rel_diff'])} | "
                 f"{x['melted_particles']} | {_pct(x['melted_particles_rel_diff'])} | "
                 f"{x['steps']} | {x['heating_governed']:.0%} | {x['wall_s']:.0f} | "
                 f"`{x['command']}` |")
    same = [x for x in r if x["heating_fraction"] == r[-1]["heating_fraction"]]
    if len(same) >= 2:
        a, b = same[0], same[-1]
        noise = (b["absorbed_J"] - a["absorbed_J"]) / a["absorbed_J"]
        spread = [x["absorbed_J_rel_diff"] for x in r[1:-1]]
        fast = min(r[:-1], key=lambda x: x["steps"])
        default = a
        L += ["",
              "Reading it (numbers from the table above):",
              "",
              f"- The Monte-Carlo noise floor of the absorbed energy is {_pct(noise)} "
              f"(f = {a['heating_fraction']:g}, ray seed {b['seed']} against seed {a['seed']}); "
              f"every fraction's Δ against f = {ref['heating_fraction']:g} lies within "
              f"{min(spread):+.1%} … {max(spread):+.1%}, inside that noise, and the depths "
              "agree to the depth measure's resolution (it moves by whole particle layers, "
              "dx = 50 µm: 55 or 100 µm at 0.1 ms depends on the seed as much as on f).",
              f"- The steps: {fast['steps']} at f = {fast['heating_fraction']:g} against "
              f"{default['steps']} at the default f = {default['heating_fraction']:g} "
              f"({fast['steps'] / default['steps'] - 1:+.0%}) and {ref['steps']} at "
              f"f = {ref['heating_fraction']:g}; above f ≈ 0.2 the acoustic limit governs "
              "almost every step, so a larger fraction gains little more.",
              "- The default stays 0.1: this short run cannot resolve a bias below the noise "
              "floor of a few per cent, and it covers only the first 0.2 ms (heating, melting, "
              "the start of drilling) at dx = 50 µm. A seed-averaged table over the full 2 ms "
              "would be needed to move it to 0.2–0.4, which this one does not contradict."]
    return L + [""]


# ------------------------------------------------------------------------------------ output
def _plot_pair(name, title, series, xlabel, ylabel):
    """series: list of (label, res, err, wall). Left: err vs res; right: err vs wall time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.6))
    for label, res, err, wall in series:
        ax[0].loglog(res, err, "o-", label=label)
        ax[1].loglog(wall, err, "o-", label=label)
    ax[0].set_xlabel(xlabel)
    ax[1].set_xlabel("wall time [s]")
    from matplotlib.ticker import NullFormatter

    for a in ax:
        a.set_ylabel(ylabel)
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
        a.xaxis.set_minor_formatter(NullFormatter())
        a.yaxis.set_minor_formatter(NullFormatter())
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(FIG / name, dpi=110)
    plt.close(fig)


def plots(store):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if "heat" in store:
        r = store["heat"]["rows"]
        _plot_pair("wp_heat.png", "2D Gaussian pulse, heat conduction (h/dx = 2)",
                   [("SPH", [x["n_across"] for x in r], [x["rel_l2_error"] for x in r],
                     [x["wall_s"] for x in r])], "particles across the box", "relative L2 error")
    if "stefan" in store:
        r = store["stefan"]["rows"]
        _plot_pair("wp_stefan.png", "Stefan melting front vs Neumann (iron, T_w - T_m = 500 K)",
                   [("SPH + phase change", [1e3 / x["dx_um"] for x in r],
                     [x["mean_front_error"] for x in r], [x["wall_s"] for x in r])],
                   "1 / dx [1/mm]", "mean relative front error")
        fig, ax = plt.subplots(figsize=(5, 3.6))
        for x in r:
            ax.plot(np.array(x["t_s"]) * 1e3, np.array(x["X_m"]) * 1e6, "o", ms=3,
                    label=f"SPH dx = {x['dx_um']:g} µm")
        ax.plot(np.array(r[0]["t_s"]) * 1e3, np.array(r[0]["X_exact_m"]) * 1e6, "k-", label="Neumann")
        ax.set_xlabel("t [ms]")
        ax.set_ylabel("front X [µm]")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(FIG / "wp_stefan_front.png", dpi=110)
        plt.close(fig)
    if "rays" in store:
        r = store["rays"]["rows"]
        series = []
        for s in ("random", "sobol"):
            sel = [x for x in r if x["sampling"] == s]
            series.append((s, [x["n_rays"] for x in sel], [x["rms_error"] for x in sel],
                           [x["median_time_s"] for x in sel]))
        _plot_pair("wp_rays.png", "Ray tracer: absorbed fraction on a plate, RMS error over seeds",
                   series, "rays", "RMS error of absorbed fraction")
    if "recoil" in store:
        r = store["recoil"]["rows"]
        fig, ax = plt.subplots(figsize=(5.5, 3.8))
        for I in sorted({x["I_W_m2"] for x in r}):
            sel = [x for x in r if x["I_W_m2"] == I and x["p_mean_eq4_Pa"] is not None]
            dts = [x["dt_s"] for x in sel]
            ax.loglog(dts, [x["p_mean_eq4_Pa"] for x in sel], "o-", label=f"eq. 4, I = {I:.0e} W/m²")
            ax.loglog(dts, [x["p_increment_Pa"] for x in sel], "k--", lw=1)
        ax.plot([], [], "k--", label="increment form (all I)")
        ax.set_xlabel("Δt [s]")
        ax.set_ylabel("life-mean recoil pressure p_s [Pa]")
        ax.set_title("Recoil pressure vs time step (iron, dx = 10 µm)", fontsize=10)
        ax.legend(fontsize=7)
        ax.grid(True, which="both", alpha=0.3)
        fig.tight_layout()
        fig.savefig(FIG / "wp_recoil.png", dpi=110)
        plt.close(fig)
    for ckey in ("coupling", "coupling_fluid"):
        if ckey not in store:
            continue
        r = [x for x in store[ckey]["rows"] if x["interval_ms"] != COUPLING_REF]
        fig, ax = plt.subplots(1, 2, figsize=(9, 3.6))
        noise = [x for x in store[ckey]["rows"] if x["interval_ms"] == COUPLING_REF and x["seed"]]
        for i, (key, label) in enumerate((("absorbed_J", "absorbed energy"),
                                          ("enthalpy_gain_J", "enthalpy gain"),
                                          ("melted_particles", "melted particles"),
                                          ("depth_end_m", "keyhole depth"))):
            d = [abs(x[f"{key}_rel_diff"]) if x[f"{key}_rel_diff"] is not None else np.nan for x in r]
            ax[0].plot([x["interval_ms"] for x in r], d, "o-", color=f"C{i}", label=label)
            ax[1].plot([x["wall_s"] for x in r], d, "o-", color=f"C{i}", label=label)
            for n in noise:
                if n[f"{key}_rel_diff"]:
                    for a in ax:
                        a.axhline(abs(n[f"{key}_rel_diff"]), color=f"C{i}", ls=":", lw=1)
        for a in ax:
            a.set_xscale("log")
        ax[0].set_xlabel("exchange interval [ms]")
        ax[1].set_xlabel("wall time [s]")
        for a in ax:
            a.set_ylabel(f"|relative difference| to {COUPLING_REF} ms")
            a.grid(True, which="both", alpha=0.3)
            a.legend(fontsize=7)
        fig.suptitle("Coupling interval (dotted: the reference with another ray seed = noise floor)", fontsize=10)
        fig.tight_layout()
        fig.savefig(FIG / f"wp_{ckey}.png", dpi=110)
        plt.close(fig)


def _pct(x):
    return "–" if x is None else f"{x:+.1%}"


def markdown(store) -> str:
    L = ["# Error against run time (work–precision)",
         "",
         "Written by `python benchmarks/work_precision.py` (all parts; `--quick` for a subset, "
         "`--part NAME [--res R ...]` for single rows). Each table gives, per row, the command "
         "that reproduces it; wall times are from the 2-core development machine, shared with "
         "other jobs (the 1-minute load average at the start of each part is given), so they "
         "vary by up to 2-3× between runs. Data: `docs/figures/work_precision.json`.",
         ""]
    if "heat" in store:
        s = store["heat"]
        r = s["rows"]
        L += ["## Heat conduction: 2D Gaussian pulse",
              "",
              "Constant-property iron (k = 50 W/(m K)), 1 × 1 mm box, pulse of radius r0 = 0.1 mm "
              "and amplitude 100 K, run until its width has grown by √2 (t0 = r0²/(4α) = 0.33 ms); "
              "exact solution T − 300 = 100 (t0/(t0+t)) exp(−r²/(4α(t0+t))) (Carslaw & Jaeger "
              "§10.2). Relative L2 error over all particles; h/dx = 2, Wendland C2, dt ≤ 0.1 h²/α. "
              f"Load {s['machine']['load_avg_1min']}.",
              "",
              "![heat](figures/wp_heat.png)",
              "",
              "| particles across | dx [µm] | particles | steps | rel. L2 error | wall [s] | command |",
              "|---|---|---|---|---|---|---|"]
        for x in r:
            L.append(f"| {x['n_across']} | {x['dx_m'] * 1e6:.2f} | {x['particles']} | {x['steps']} | "
                     f"{x['rel_l2_error']:.3e} | {x['wall_s']:.2f} | `{x['command']}` |")
        L += ["", f"Observed order (error ∝ (1/dx)^-p): p = {-_order([x['n_across'] for x in r], [x['rel_l2_error'] for x in r]):.2f}; "
              f"error ∝ wall^{_order([x['wall_s'] for x in r], [x['rel_l2_error'] for x in r]):.2f}.", ""]
    if "stefan" in store:
        s = store["stefan"]
        r = s["rows"]
        L += ["## Stefan melting front",
              "",
              "`scenes/stefan_1d.toml`: iron with constant properties "
              "(`scenes/materials/iron_stefan.toml`, α = 7.65e-6 m²/s), solid at T_m = 1811 K, wall "
              "held at T_m + 500 K (St = 1.68, λ = 0.7534), 2D strip 300 × 400 µm, fluid off, heat "
              "conduction + phase change through `CoupledRun` (PhaseChangeStep after every step). "
              "Front = where h crosses h_sol + H_f/2 on the middle rows, interpolated; error = mean "
              "of |X − 2λ√(αt)| / (2λ√(αt)) over the samples every 0.1 ms with t ≥ 0.5 ms, to "
              f"2.5 ms (X = 208 µm). Test: `tests/physics/test_stefan_sph.py`. Load {s['machine']['load_avg_1min']}.",
              "",
              "![stefan](figures/wp_stefan.png) ![front](figures/wp_stefan_front.png)",
              "",
              "| dx [µm] | particles | steps | mean front error | X(2.5 ms) [µm] (exact) | max liquid T error / ΔT | wall [s] | command |",
              "|---|---|---|---|---|---|---|---|"]
        for x in r:
            L.append(f"| {x['dx_um']:g} | {x['particles']} | {x['steps']} | {x['mean_front_error']:.2%} | "
                     f"{x['X_end_m'] * 1e6:.1f} ({x['X_exact_end_m'] * 1e6:.1f}) | {x['T_liquid_error']:.2%} | "
                     f"{x['wall_s']:.1f} | `{x['command']}` |")
        L += ["", f"Observed order p = {-_order([1 / x['dx_um'] for x in r], [x['mean_front_error'] for x in r]):.2f}. "
              "Rows stored before issue 13 were run with the plain sum (`conduction = "
              "\"cleary_monaghan\"`), whose front lags the exact one by about 0.8 dx: the "
              "fixed-temperature wall is its particles' temperature, which puts the effective "
              "Dirichlet surface inside the wall, a first-order error. The corrected sum "
              "(default since) extrapolates the free field through the wall value: see *Heat "
              "conduction at free surfaces and held walls* below.", ""]
    if "conduction" in store:
        L += _markdown_conduction(store["conduction"])
    if "rays" in store:
        s = store["rays"]
        r = s["rows"]
        L += ["## Ray tracer: absorptance against rays, random vs Sobol",
              "",
              "Gaussian beam (w = 100 µm) on a square plate of half-width 0.8 w, A = 0.5; exact "
              "absorbed fraction A·erf(0.8√2)². RMS error over "
              f"{r[0]['seeds']} seeds, median trace time (`benchmarks/raytrace.py::work_precision`). "
              f"Load {s['machine']['load_avg_1min']}.",
              "",
              "![rays](figures/wp_rays.png)",
              "",
              "| sampling | rays | RMS error | median time [ms] | command |",
              "|---|---|---|---|---|"]
        for x in r:
            L.append(f"| {x['sampling']} | {x['n_rays']} | {x['rms_error']:.2e} | "
                     f"{x['median_time_s'] * 1e3:.2f} | `{x['command']}` |")
        for smp in ("random", "sobol"):
            sel = [x for x in r if x["sampling"] == smp]
            L.append(f"\n{smp}: error ∝ N^{_order([x['n_rays'] for x in sel], [x['rms_error'] for x in sel]):.2f}.")
        L.append("")
    if "recoil" in store:
        r = store["recoil"]["rows"]
        L += ["## Recoil pressure against Δt",
              "",
              "One evaporating surface particle of iron (dx = 10 µm) under a constant absorbed "
              "intensity I, from entry into the evaporation range to deletion "
              "(`benchmarks/recoil_dt.py`, case B; the full study is `docs/recoil_dt_study.md`). "
              "Paper eq. 4 (Q_s = e m/Δt from the stock of excess enthalpy) gives a life-mean "
              "p_s ∝ 1/Δt that does not depend on I; the increment form (the default, "
              "`recoil_mode = \"increment\"`) gives the §3 reference value for every Δt.",
              "",
              "![recoil](figures/wp_recoil.png)",
              "",
              "| I [W/m²] | Δt [s] | steps in range | mean p_s eq. 4 [Pa] | share unconverged (eq. 4) | p_s increment [Pa] | command |",
              "|---|---|---|---|---|---|---|"]
        for x in r:
            pm = "–" if x["p_mean_eq4_Pa"] is None else f"{x['p_mean_eq4_Pa']:.3g}"
            pi = "–" if x["p_increment_Pa"] is None else f"{x['p_increment_Pa']:.3g}"
            L.append(f"| {x['I_W_m2']:.0e} | {x['dt_s']:.0e} | {x['steps_in_range']} | {pm} | "
                     f"{x['share_unconverged']:.2f} | {pi} | `{x['command']}` |")
        L += ["", "Not yet measured: the keyhole depth against Δt in a coupled run with recoil on "
              "(the coupling scene below runs with recoil off).", ""]
    for ckey in ("coupling", "coupling_fluid"):
        if ckey not in store:
            continue
        s = store[ckey]
        r = s["rows"]
        fluid = s.get("fluid")
        L += ["## Coupling interval" + (" (fluid on)" if fluid else " (fluid off)"),
              "",
              "`benchmarks/scenes/coupling_interval.toml`: iron plate 12 × 12 × 6 particles at "
              "dx = 40 µm on two wall layers, 3 kW Gaussian beam of 0.3 mm, 0.4 ms, phase change "
              "(with evaporation and deletion) on, recoil off, "
              + ("fluid **on**" if fluid else "fluid **off** (particles stay put; the crater "
                 "grows only by evaporated particles being deleted)")
              + "; 50 000 Sobol rays per exchange, iron optics table. The ray tracer is called "
              "in-process (`DirectExchange` in this file: the client's `trace_surface` on the "
              "server's STL bytes, no sockets). Reference: 0.025 ms. Quantities at 0.4 ms: "
              "absorbed energy (tracer), enthalpy gain of the particles, particles melted at least "
              "once (including evaporated ones), keyhole depth of the surface reconstructed at the "
              "end. The last row repeats the reference with another ray seed: differences below "
              f"it are Monte-Carlo noise. Load {s['machine']['load_avg_1min']}.",
              "",
              f"![coupling](figures/wp_{ckey}.png)",
              "",
              "| interval [ms] | seed | exchanges | SPH steps | absorbed [J] | Δ | enthalpy gain [J] | Δ | melted | Δ | evaporated | depth [µm] | Δ | deposited/absorbed | wall [s] (trace) | command |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for x in r:
            L.append(f"| {x['interval_ms']:g} | {x['seed']} | {x['exchanges']} | {x['steps']} | "
                     f"{x['absorbed_J']:.4f} | {_pct(x['absorbed_J_rel_diff'])} | "
                     f"{x['enthalpy_gain_J']:.4f} | {_pct(x['enthalpy_gain_J_rel_diff'])} | "
                     f"{x['melted_particles']} | {_pct(x['melted_particles_rel_diff'])} | "
                     f"{x['evaporated_particles']} | {x['depth_end_m'] * 1e6:.0f} | "
                     f"{_pct(x['depth_end_m_rel_diff'])} | {x['deposited_J'] / x['absorbed_J']:.3f} | "
                     f"{x['wall_s']:.1f} ({x['trace_s']:.1f}) | "
                     f"`{x['command']}` |")
        by = {x["interval_ms"]: x for x in r if x["seed"] == 0}
        ratios = ", ".join(f"{ms:g} ms: {x['deposited_J'] / x['absorbed_J']:.3f}" for ms, x in by.items())
        noise_rows = [x for x in r if x["seed"] not in (0, None)]
        nz = noise_rows[0] if noise_rows else None
        g01 = by.get(0.1, {}).get("enthalpy_gain_J_rel_diff")
        L += ["", "Reading it (numbers from the table above):", "",
              "- Heat sources stay where the tracer put them for the interval and are re-deposited "
              "on the matter in their reach at every neighbour rebuild and deletion, following the "
              "beam to the first matter below when their receivers are gone "
              "(`coupling.source_follow = \"beam\"`, `sph_server/heat/heat_sources.py`; with the "
              "paper's per-particle sources an evaporated particle's power reached no one until "
              "the next exchange). deposited/absorbed = " + ratios + ": what is left is power "
              "absorbed on triangles with no matter beneath them (booked as `source_lost_J`).",
              "- The enthalpy gain and the melted count approach the reference as the interval "
              "shrinks; at the paper's 0.1 ms the enthalpy gain is "
              + (f"{g01:+.0%}" if g01 is not None else "–") + " off the 0.025 ms reference."
              + (f" The Monte-Carlo noise floor (reference with ray seed {nz['seed']}) is "
                 f"{_pct(nz['absorbed_J_rel_diff'])} in absorbed energy and "
                 f"{_pct(nz['enthalpy_gain_J_rel_diff'])} in enthalpy gain." if nz else ""),
              ("- With fluid on the absorbed energy itself depends on the interval: the tracer "
               "sees the surface of the interval's start while the crater deepens, so the "
               "multiple-reflection gain lags. The keyhole depth of this tiny plate (240 µm thick, "
               "no side walls, no surface tension or recoil) is not meaningful: melt runs off the "
               "edges and the crater reaches the bottom within 0.4 ms." if fluid else
               "- With fluid off the absorbed energy hardly depends on the interval (the flat "
               "crater changes little what the tracer sees); what differs is what reaches the "
               "particles."),
              ""]
        L.append("")
    for qkey in ("coupling_quick", "coupling_quick_none"):
        if qkey in store:
            L += _markdown_coupling_quick(store[qkey])
    if "heating" in store:
        L += _markdown_heating(store["heating"])
    return "\n".join(L) + "\n"


def _markdown_coupling_quick(s):
    r = s["rows"]
    follow = r[0]["source_follow"]
    times = sorted({round(k["t"], 9) for k in r[0]["keyhole"]
                    if abs(k["t"] / 1e-4 - round(k["t"] / 1e-4)) < 1e-6})  # every 0.1 ms
    L = [f"## Coupling interval on the quick spot weld (sources: `source_follow = \"{follow}\"`)",
         "",
         "`benchmarks/scenes/coupling_quick.toml` (a quick spot weld: iron, 3 kW, 0.3 mm spot, "
         "dx = 40 µm, 0.6 mm plate, fluid, recoil, "
         f"11 250 particles, run to {r[0]['t_end_s'] * 1e3:g} ms) at each exchange interval "
         "against the 0.025 ms reference, "
         "ray tracer in-process. Depth: axial keyhole depth of the reconstructed surface at "
         "the times every run has a surface for (the first exchange is at t = 0). "
         + ("Sources follow the beam: re-deposited at each neighbour rebuild and moved along "
            "the beam to the first matter when their receivers are gone "
            "(`sph_server/heat/heat_sources.py`)." if follow == "beam" else
            "Sources are the paper's: fixed on the particles chosen at the exchange.")
         + f" Load {s['machine']['load_avg_1min']}.",
         "",
         "| interval [ms] | " + " | ".join(f"depth {t * 1e3:g} ms [µm]" for t in times[1:])
         + " | absorbed [J] | Δ | enthalpy gain [J] | Δ | source lost / absorbed | wall [s] | command |",
         "|---|" + "---|" * (len(times) - 1) + "---|---|---|---|---|---|---|"]
    for x in sorted(r, key=lambda x: -x["interval_ms"]):
        ds = []
        for t in times[1:]:
            d = _depth_at(x, t)
            ds.append("–" if d is None else f"{d * 1e6:.0f}")
        L.append(f"| {x['interval_ms']:g} | " + " | ".join(ds) + f" | {x['absorbed_J']:.4f} | "
                 f"{_pct(x['absorbed_J_rel_diff'])} | {x['enthalpy_gain_J']:.4f} | "
                 f"{_pct(x['enthalpy_gain_J_rel_diff'])} | "
                 f"{x['source_lost_J'] / x['absorbed_J']:.3f} | {x['wall_s']:.0f} | `{x['command']}` |")
    return L + [""]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", action="append",
                    choices=["heat", "stefan", "conduction", "rays", "recoil", "coupling",
                             "coupling_quick", "heating"],
                    help="run only this part (repeatable); default all")
    ap.add_argument("--res", type=float, nargs="+",
                    help="resolutions of the part: heat particles across, stefan dx in µm, "
                         "coupling intervals in ms")
    ap.add_argument("--quick", action="store_true", help="a fast subset of every part")
    ap.add_argument("--fluid", action="store_true", help="coupling: run the scene with fluid on")
    ap.add_argument("--coupling-seed", type=int, help="coupling: ray seed of the --res runs")
    ap.add_argument("--source-follow", choices=["beam", "none"],
                    help="coupling_quick: override coupling.source_follow (default: the scene's)")
    ap.add_argument("--end", type=float,
                    help="coupling_quick: end time in ms (default the scene's); heating: "
                         f"(default {HEATING_END_MS:g})")
    ap.add_argument("--no-docs", action="store_true", help="print only; do not touch docs/")
    args = ap.parse_args(argv)
    parts = args.part or ["heat", "stefan", "rays", "recoil", "coupling"]
    if args.res and len(parts) != 1:
        ap.error("--res needs exactly one --part")
    FIG.mkdir(parents=True, exist_ok=True)
    store = json.loads(STORE.read_text()) if STORE.exists() else {}
    for part in parts:
        machine = _machine()
        t0 = time.perf_counter()
        if part == "heat":
            rows = part_heat(args.res or (HEAT_RES_QUICK if args.quick else HEAT_RES))
        elif part == "stefan":
            rows = part_stefan(args.res or (STEFAN_RES_QUICK if args.quick else STEFAN_RES))
        elif part == "conduction":
            rows = part_conduction(args.quick)
        elif part == "rays":
            rows = part_rays(4 if args.quick else 12)
        elif part == "recoil":
            rows = part_recoil()
        elif part == "heating":
            if args.res and args.coupling_seed is not None:
                rows = [coupled_run(None, seed=args.coupling_seed, scene_path=WELD_SCENE,
                                    end_s=(args.end or HEATING_END_MS) * 1e-3,
                                    heating_fraction=f) for f in args.res]
                for x in rows:  # one row of the table, printed, not stored over it
                    print(f"heating: fraction {x['heating_fraction']:g} seed {x['seed']}: "
                          f"absorbed {x['absorbed_J']:.4f} J, {x['steps']} steps", flush=True)
            else:
                rows = part_heating(args.res or (HEATING_RES_QUICK if args.quick else HEATING_RES),
                                    end_ms=args.end)
        elif part == "coupling_quick":
            rows = part_coupling_quick(args.res or (COUPLING_RES_QUICK if args.quick else COUPLING_RES),
                                       follow=args.source_follow, end_ms=args.end)
        else:
            rows = part_coupling(args.res or (COUPLING_RES_QUICK if args.quick else COUPLING_RES),
                                 seed=args.coupling_seed, noise=not args.res,
                                 fluid=args.fluid or None)
        entry = {"rows": rows, "machine": machine, "part_wall_s": time.perf_counter() - t0,
                 "quick": bool(args.quick), "fluid": bool(args.fluid)}
        print(f"{part}: {entry['part_wall_s']:.1f} s", flush=True)
        if ((args.res and part not in ("coupling_quick", "heating")) or args.no_docs
                or (part == "heating" and args.res and args.coupling_seed is not None)):
            continue  # single rows are printed, not stored over the full table
        key = part + ("_fluid" if part == "coupling" and args.fluid else "")
        if part == "coupling_quick" and args.source_follow == "none":
            key += "_none"
        store[key] = entry
    if not args.no_docs:
        STORE.write_text(json.dumps(store, indent=1))
        plots(store)
        (DOCS / "work_precision.md").write_text(markdown(store))
        print(f"wrote {DOCS / 'work_precision.md'} and {FIG}/wp_*.png")


if __name__ == "__main__":
    main()
