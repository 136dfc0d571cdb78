"""``summary.json`` of a run (contract: DESIGN.md "Output of a run").

The energy book of a run with exchange windows: ``laser_J`` (P·t), ``absorbed_J`` (what the
tracer absorbed), ``escaped_J`` / ``lost_J`` (the tracer's), ``source_lost_J`` (absorbed power
that found no particle or was below the threshold), ``deposited_J`` (Σ over steps of dt Σ m q
over the particles that received it), ``enthalpy_gain_J``, ``evaporated_J``, ``ejected_J`` and
``residual_rel = (enthalpy_gain + evaporated + ejected − deposited) / deposited``. The SPH side
conserves energy exactly, so the residual is round-off unless something is wrong.  With
symmetry planes every energy and mass is the full body's (the simulated part's times M);
particle counts are the simulated part's (``summary["symmetry"]`` says so).
"""

from __future__ import annotations

import math

import numpy as np


def total_enthalpy(sim) -> float:
    """Σ m h over the simulated particles, J (0 without a thermal state)."""
    p = sim.particles
    return float(np.sum(p.m * p.h)) if sim.has_thermal else 0.0


def _symmetry(planes, M) -> dict:
    return {"planes": list(planes), "full_body_factor": M,
            "energies_and_masses": "full body (the simulated part x M)",
            "particle_counts": "simulated part"}


def _stability(st) -> dict:
    return {"smallest_dt": st["smallest_dt"], "rejected_steps": st["rejected_steps"],
            "governing": st["governing"], "warnings": st["warnings"],
            **{k: st[k] for k in ("solid_substeps", "solid_mass_scaling") if k in st}}


def coupling_warnings(cfg) -> list[str]:
    """Notices for ``stability.warnings`` about the ``[coupling]`` choices of a run.

    ``source_follow = "none"`` (the paper's fixed heat sources) with ``exchange_trigger_dx``
    is a rule that is not shown to converge to the limit of the default "beam": on the quarter
    spot weld at f = 0.5 it ended 7-11 % below that limit's band (docs/results.md, "Exchanges
    at the surface's pace"; the key's docstring in ``sph_server.base.scene_sections``). With
    fixed intervals "none" is the paper-literal setting and gets no notice.

    cfg : ``CouplingConfig``. Returns a list of one-line strings (empty: nothing to say).
    """
    if cfg.source_follow == "none" and cfg.exchange_trigger_dx is not None:
        return [f"coupling: source_follow = 'none' with exchange_trigger_dx = "
                f"{cfg.exchange_trigger_dx:g} is not shown to converge (the paper's fixed "
                f"sources ended 7-11 % below the band of the default 'beam' on the quarter "
                f"spot weld; docs/results.md)"]
    return []


def output_summary(run) -> dict:
    """The summary of a run in output windows (no exchange): ``scene``, ``sim_time_s``,
    ``wall_time_s``, ``steps``, ``exchanges`` (0), ``particles_initial``,
    ``particles_evaporated`` (0), ``keyhole`` ([]), ``energy``, ``stability``, ``frames``,
    ``checkpoint``."""
    from sph_server.run.output import CHECKPOINT_NAME

    sim, scene = run.sim, run.scene
    st = sim.stats.as_dict()
    planes = sim.ghosts is not None and scene.sections["domain"].symmetry
    full = 2 ** len(planes) if planes else 1  # symmetry planes: simulated part -> full body
    summary = {
        "scene": scene.name,
        "sim_time_s": sim.t,
        "wall_time_s": run.wall_s(),
        "steps": st["steps"],
        "exchanges": 0,
        "particles_initial": run.n_initial,
        "particles_evaporated": 0,
        "keyhole": [],
        "energy": {"laser_J": 0.0, "absorbed_J": 0.0,
                   "enthalpy_gain_J": full * (total_enthalpy(sim) - run.book.enthalpy_initial_J),
                   "evaporated_J": 0.0, "residual_rel": None},
        "stability": _stability(st),
        "frames": run.frame_index,
        "checkpoint": str(run.out / CHECKPOINT_NAME),
    }
    if planes:
        summary["symmetry"] = _symmetry(planes, full)
    for key, val in list(summary["energy"].items()):
        if isinstance(val, float) and not math.isfinite(val):
            raise RuntimeError(f"summary energy.{key} is not finite: {val}")
    return summary


def exchange_summary(run) -> dict:
    """The summary of a run in exchange windows (module docstring)."""
    sim, b = run.sim, run.book
    ph = run.phase.step if run.phase is not None else None
    M = run.full_factor  # simulated part -> full body (1 without symmetry planes)
    evap_J = M * ph.evaporated_energy if ph else 0.0
    ej = run.ejection.limit if run.ejection is not None else None
    ejected_J = M * ej.ejected_energy if ej else 0.0
    gain = M * (total_enthalpy(sim) - b.enthalpy_initial_J)
    residual = ((gain + evap_J + ejected_J - b.deposited_J) / b.deposited_J
                if b.deposited_J > 0 else None)
    st = sim.stats.as_dict()
    warnings = list(st["warnings"])
    if run.recoil is not None and getattr(run.recoil, "unconverged", 0):
        warnings.append(f"recoil: eq. 5 had no root for {run.recoil.unconverged} particle-steps")
    warnings += coupling_warnings(run.cfg)
    if ej is not None and ej.density_out_count:
        warnings.append(f"fluid: {ej.density_out_count} particles left the valid density range "
                        f"[{ej.rho_lo:g}, {ej.rho_hi:g}] kg/m^3 (fluid.density_limits) and were "
                        f"taken out, booked as ejected")
    out = {
        "scene": run.scene.name,
        "sim_time_s": sim.t,
        "wall_time_s": run.wall_s(),
        "steps": st["steps"],
        "exchanges": len(run.exchanges),
        "particles_initial": run.n_initial,
        "particles_final": sim.particles.n,
        "particles_evaporated": ph.evaporated_count if ph else 0,
        "evaporated_mass_kg": M * ph.evaporated_mass if ph else 0.0,
        "particles_ejected": ej.ejected_count if ej else 0,
        "keyhole": run.keyhole,
        "energy": {**{k: v for k, v in b.as_dict().items() if k != "enthalpy_initial_J"},
                   "enthalpy_gain_J": gain, "evaporated_J": evap_J, "ejected_J": ejected_J,
                   "residual_rel": residual},
        "stability": {**_stability(st), "warnings": warnings,
                      # particles taken out for their density (fluid.density_limits), if any
                      **({"density_out": ej.density_out_count}
                         if ej is not None and ej.density_out_count else {})},
        "exchange_log": run.exchanges,
        "resolution": {"dx_m": sim.dx, "h_m": sim.h},
    }
    if run.planes:
        out["symmetry"] = _symmetry(run.planes, M)
    return out
