"""Multiple time stepping of the elastic solid (``[solver] solid_substeps``).

The solid's stress and motion advance in substeps of its own stable step inside each melt
step (``Simulation._multirate_step``).  Checked here:

* the validation cases of ``test_elastic_in_simulation`` — free thermal expansion, the
  bar's period, the column under its weight — give the same answers with substeps as
  without, within the same tolerances (and close to the single-rate answer);
* a melt pool on a free elastic plate (heated, melting, no walls, no gravity): total
  momentum is conserved to round-off and the enthalpy book closes (gain = deposited);
* the melt step is ``k`` solid steps long and the substep count is in the stats,
  the checkpoint resumes bit for bit, the scene key is validated, and ``summary.json``
  reports ``stability.solid_substeps``.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from sph_server.base import particles as P
from sph_server.heat.enthalpy import h_liquidus, thermo_params
from sph_server.heat.phase_change import PhaseChangeStep
from sph_server.base.scene import SceneError
from sph_server.solver.simulation import Simulation

from tests.physics.test_elastic_in_simulation import (DX, IRON, column_under_gravity, one_thread,  # noqa: F401
                                                   scene, solid_box)

ROOT = Path(__file__).resolve().parents[2]


def free_expansion(substeps, mass_scaling=1.0, ramp_transits=5):
    """The 10x10 block of ``test_free_thermal_expansion_is_alpha_dT``: (strain / alpha dT
    per axis, max |p| and max |S| over K alpha dT, the simulation).  The heating ramp lasts
    ``ramp_transits`` transits of the unscaled P wave across the block, the hold after it 25
    of the scaled one (sqrt(s) longer: the scaled block rings sqrt(s) times slower, damped
    per period as unscaled)."""
    n, dT = 10, 500.0
    sim = Simulation.from_scene(scene([solid_box(n, n)], {"solid_viscosity": 1.0},
                                      solver={"solid_substeps": substeps,
                                              "solid_mass_scaling": mass_scaling}))
    p = sim.particles
    x0 = p.x.copy()
    transit = n * DX / sim.c_solid
    ramp = ramp_transits * transit
    sim.set_heat_source(np.full(p.n, IRON.c_s * dT / ramp))
    sim.advance_to(ramp)
    sim.set_heat_source(np.zeros(p.n))
    sim.advance_to(ramp + 25 * transit * math.sqrt(mass_scaling))
    assert np.allclose(p.T, 300.0 + dT, rtol=1e-9)
    scale = sim.K * IRON.alpha_lin * dT
    strain = [(np.ptp(p.x[:, ax]) / np.ptp(x0[:, ax]) - 1.0) / (IRON.alpha_lin * dT)
              for ax in (0, 1)]
    return np.array(strain), np.max(np.abs(p.p)) / scale, np.max(np.abs(sim.S)) / scale, sim


@pytest.mark.validation
@pytest.mark.parametrize("substeps", [8, "auto"])
def test_free_expansion_with_substeps(substeps):
    """Same tolerances as the single-rate case (strain within 5 % of alpha dT, p and S
    below 2 % of K alpha dT); the strain within 0.2 % of the single-rate answer (measured:
    1.00321 single-rate, 1.00313 with 8, 1.00239 with "auto", whose 5 steps hold up to
    256 substeps: nothing but the heating ramp's schedule bounds them)."""
    ref, _, _, single = free_expansion(1)
    strain, p_rel, s_rel, sim = free_expansion(substeps)
    assert np.all(np.abs(strain - 1.0) < 0.05), strain
    assert np.all(np.abs(strain - ref) < 2e-3), (strain, ref)
    assert p_rel < 0.02 and s_rel < 0.02, (p_rel, s_rel)
    sub = sim.stats.as_dict()["solid_substeps"]
    cap = 8 if substeps == 8 else 256
    assert sub["max"] == cap and sub["steps"] == sim.stats.steps
    # the substeps are the solid's own steps: as many as the single-rate run took
    assert abs(sub["total"] - single.stats.steps) <= 4, (sub, single.stats.steps)
    assert sim.stats.steps < single.stats.steps / cap + 4


@pytest.mark.validation
def test_bar_period_with_substeps():
    """The free-free bar of ``test_bar_longitudinal_period`` with 8 substeps per step:
    the period within 10 % of 2 L / sqrt(E / rho_s) (measured 1.0450, as single-rate)."""
    nx, ny = 40, 8
    sim = Simulation.from_scene(scene([solid_box(nx, ny)],
                                      {"solid_viscosity": 0.1, "solid_artificial_stress": 0.0},
                                      solver={"solid_substeps": 8}))
    p = sim.particles
    length = nx * DX
    c_bar = math.sqrt(IRON.E / IRON.rho_s)
    p.v[:, 0] = 1e-3 * c_bar * np.cos(math.pi * p.x[:, 0] / length)
    sim.refresh()
    period = 2 * length / c_bar
    left = np.zeros(p.n, dtype=bool)
    left[np.flatnonzero(p.x[:, 0] < length / 2)] = True
    sim.add_permute_listener(lambda order: left.__setitem__(slice(None), left[order]))
    ts, us = [], []
    while sim.t < period:
        sim.step()
        ts.append(sim.t)
        us.append(p.v[left, 0].mean())
    ts, us = np.array(ts), np.array(us)
    assert sim.stats.substeps_max == 8 and len(ts) < 40  # ~26 melt steps of 8
    k = np.flatnonzero(us[:-1] * us[1:] < 0)
    zc = ts[k] - us[k] * (ts[k + 1] - ts[k]) / (us[k + 1] - us[k])
    assert zc.shape[0] == 2, zc
    measured = 2 * (zc[1] - zc[0])
    assert abs(measured / period - 1.0) < 0.10, measured / period


@pytest.mark.validation
def test_column_with_substeps():
    """The column of ``test_column_on_wall_under_its_weight`` with 8 substeps (gravity is
    the slow force, the wall clamp a fast one): mid-column pressure within 12 % and top
    shortening within 20 % of the plane-stress statics (measured 1.082 and 1.129; single-rate
    1.08 and 1.13)."""
    sim, ratio_p, ratio_d = column_under_gravity(solver={"solid_substeps": 8})
    assert sim.stats.substeps_max == 8
    assert abs(ratio_p - 1.0) < 0.12, ratio_p
    assert abs(ratio_d - 1.0) < 0.20, ratio_d
    assert sim.particles.x[sim.solid.view(bool), 1].min() > 0.0


def melt_pool_plate(substeps="auto", mass_scaling=1.0, solver_keys=None):
    """A free 16 x 6 iron plate (no walls, no gravity), its top-centre 4 x 2 particles
    heated past the liquidus in ~60 melt steps: they melt (PhaseChangeStep) and the plate
    around them expands thermally.  The melt's c0 = 50 m/s against the solid's ~6 km/s:
    each melt step holds ~100 solid steps.  ``solver_keys``: more ``[solver]`` keys."""
    nx, ny = 16, 6
    # evaporation = "enthalpy": the pool passes T_v late in the 150 steps, and vapour leaving
    # by the mass-flux rule carries its momentum off (no recoil here), which is not what the
    # momentum book of the melt-solid coupling is about
    sc = scene([solid_box(nx, ny)], {"fluid": True, "phase_change": True,
                                     "heat_conduction": True, "laminar_viscosity": True,
                                     "evaporation": "enthalpy"},
               fluid={"c0": 50.0, "rho0": IRON.rho_s, "nu": 1e-4},
               # the scene's heating limit (a phase-change scene has one) loosened so that the
               # melt's acoustic limit sets dt, as the ~100 substeps per step below assume
               solver={"solid_substeps": substeps, "heating_fraction": 1.0,
                       "solid_mass_scaling": mass_scaling, **(solver_keys or {})})
    sim = Simulation.from_scene(sc)
    p = sim.particles
    spot = (np.abs(p.x[:, 0] - 0.5 * nx * DX) < 2 * DX) & (p.x[:, 1] > (ny - 2) * DX)
    dt_melt = sc.solver.cfl * sim.h / sim.c0
    q = np.where(spot, (h_liquidus(thermo_params(IRON)) + 0.3 * IRON.H_f - p.h) / (60 * dt_melt),
                 0.0)
    sim.set_heat_source(q)
    return sim, spot


def test_melt_pool_on_elastic_plate_conserves_momentum_and_energy():
    """150 melt steps: the spot melts, and throughout total momentum stays at round-off of
    the momentum that moves (|sum m v| < 1e-10 sum m |v|), the enthalpy gain equals the
    deposited sum of dt m q to 1e-12, and the melt steps hold ~100 substeps each."""
    sim, _ = melt_pool_plate()
    p = sim.particles
    phase_step = PhaseChangeStep(sim)
    H0 = np.sum(p.m * p.h)
    deposited = 0.0
    worst = 0.0
    for _ in range(150):
        dt = sim.step()
        deposited += dt * np.sum(p.m * p.q_source)
        phase_step(sim)
        mom = np.abs((p.m[:, None] * p.v).sum(axis=0)).max()
        scale = np.sum(p.m * np.linalg.norm(p.v, axis=1))
        worst = max(worst, mom / scale)
    liquid = p.phase == P.PHASE_LIQUID
    assert liquid.sum() >= 8, liquid.sum()  # the spot melted
    solid = sim.solid.view(bool)
    assert np.max(np.abs(sim.S[solid])) > 1e6  # thermal stress around the hot spot
    assert worst < 1e-10, worst
    gain = np.sum(p.m * p.h) - H0
    assert abs(gain - deposited) < 1e-12 * deposited, (gain, deposited)
    sub = sim.stats.as_dict()["solid_substeps"]
    assert 50 < sub["mean"] < 200 and sub["steps"] == 150, sub
    assert sim.stats.governing.get("acoustic", 0) > 100  # the melt's limit sets dt
    for arr in (p.x, p.v, p.rho, sim.S):
        assert np.all(np.isfinite(arr))


def test_resume_with_substeps_is_bit_for_bit():
    """The melt-pool plate stopped after 30 steps and resumed from ``state()`` follows the
    uninterrupted run to the last bit for 30 more (the solid's fast rates are in the
    checkpoint as ``rate_a_solid`` / ``rate_drho_solid``)."""
    sim, _ = melt_pool_plate()
    for _ in range(30):
        sim.step()
    state = {k: np.copy(v) for k, v in sim.state().items()}
    stats = sim.stats.as_dict()
    for _ in range(30):
        sim.step()
    resumed = Simulation.from_state(sim.scene, state, stats)  # the heating is in the state
    for _ in range(30):
        resumed.step()
    a, b = sim.state(), resumed.state()
    assert "rate_a_solid" in a and a.keys() == b.keys()
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    assert resumed.stats.as_dict()["solid_substeps"] == sim.stats.as_dict()["solid_substeps"]


def test_solid_substeps_key_is_validated():
    for bad, msg in ((0, "solid_substeps' must be an integer >= 1"),
                     ("many", "solid_substeps' must be an integer >= 1"),
                     (2.5, "solid_substeps' must be an integer or a string"),
                     (True, "solid_substeps' must be an integer or a string")):
        with pytest.raises(SceneError, match=msg):
            scene([solid_box(3, 3)], solver={"solid_substeps": bad})
    assert scene([solid_box(3, 3)]).solver.solid_substeps == 1
    # a rigid solid ignores the key: no substeps, the stats carry no count
    rigid = scene([solid_box(3, 3)], {"solid": "rigid"}, solver={"solid_substeps": "auto"})
    sim = Simulation.from_scene(rigid)
    assert not sim.multirate and "solid_substeps" not in sim.stats.as_dict()


def test_summary_reports_the_substeps(tmp_path):
    """``scenes/thermal_expansion_block.toml`` cut to 1e-6 s with ``solid_substeps = 16``
    through ``run_scene``: ``summary.json``'s ``stability.solid_substeps`` holds max 16 and
    the mean (the last step, shortened to the end time, may hold fewer)."""
    from sph_server.run import run_scene

    text = (ROOT / "scenes" / "thermal_expansion_block.toml").read_text()
    text = re.sub(r"(?m)^end_time\s*=.*$", "end_time = 1.0e-6", text)
    text, n = re.subn(r"(?m)^\[solver\]\s*$", "[solver]\nsolid_substeps = 16", text)
    assert n == 1
    path = tmp_path / "block.toml"
    path.write_text(text)
    run_scene(path, tmp_path / "out")
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    sub = summary["stability"]["solid_substeps"]
    assert sub["max"] == 16 and 1 <= sub["mean"] <= 16 and sub["steps"] == summary["steps"]
    assert summary["stability"]["rejected_steps"] == 0
