"""Evaporation by the vapour mass flux (issue 11, item 3; sph_server.heat.phase_change.evaporate_mass).

The Chen–Wang closure behind eq. 2 sends the vapour mass flux ṁ = Q_s/(A H_v) away: with
``[physics] evaporation = "mass_flux"`` that mass leaves the particle with its latent heat, and
a column under a constant absorbed flux then ablates at the steady speed of the energy balance
v = q / (ρ (h_ev0 − h(T_0) + H_v)) (the enthalpy model holds the melt at T_v on the evaporation
plateau, so h(T_s) of the surface is h_ev0).
"""

import numba
import numpy as np
import pytest

from sph_server.heat import enthalpy as en
from sph_server.heat.heat_sources import deposit
from sph_server.base.materials import load_material
from sph_server.heat.phase_change import MIN_VOLUME_FRACTION, HeatingLimit, PhaseChangeStep, evaporate_mass
from sph_server.base.scene import scene_from_dict
from sph_server.solver.simulation import Simulation


def _block(dx, nx, nz, evaporation="mass_flux", T0=300.0):
    doc = {"name": "column", "dim": 3, "end_time": 1.0, "material": "iron",
           "physics": {"fluid": False, "heat_conduction": True, "gravity": False,
                       "phase_change": True, "evaporation": evaporation},
           "solver": {"dx": dx},
           "box": [{"kind": "solid", "lower": [0, 0, -nz * dx], "upper": [nx * dx, nx * dx, 0.0],
                    "temperature": T0}]}
    sim = Simulation.from_scene(scene_from_dict(doc, "column"))
    sim.refresh_neighbours()
    return sim


def test_vapour_leaves_with_its_latent_heat_and_the_book_closes():
    sim = _block(20e-6, 4, 4)
    p = sim.particles
    par = sim.params_table[0]
    h0, H_v = en.h_evap_start(par), par[en.H_V]
    rng = np.random.default_rng(2)
    hot = p.x[:, 2] > -2 * sim.dx
    p.h[hot] = h0 + rng.uniform(0.0, 0.5, np.count_nonzero(hot)) * H_v
    p.h[~hot] = rng.uniform(0.3, 1.0, np.count_nonzero(~hot)) * h0
    p.q_source[:] = rng.uniform(1e9, 2e9, p.n)
    m0, h_before, P0 = p.m.copy(), p.h.copy(), p.m * p.q_source
    E0 = float(np.sum(p.m * p.h))
    step = PhaseChangeStep(sim)
    assert step(sim) == 0                      # nobody below 5 % of its volume yet
    dm = m0 * np.maximum(h_before - h0, 0.0) / H_v
    np.testing.assert_allclose(p.m, m0 - dm, rtol=1e-15)
    assert step.evaporated_mass == pytest.approx(dm.sum(), rel=1e-14)
    # the vapour carries h_ev1 = h_ev0 + H_v; what stays is liquid at h_ev0 (T = T_v)
    assert step.evaporated_energy == pytest.approx(dm.sum() * en.h_evap_end(par), rel=1e-14)
    assert np.all(p.h[hot] == h0) and np.all(p.T[hot] == par[en.T_VAP]) and np.all(p.phase[hot] == 1)
    assert float(np.sum(p.m * p.h)) + step.evaporated_energy == pytest.approx(E0, rel=1e-14)
    # each particle keeps the laser power it was given
    np.testing.assert_allclose(p.m * p.q_source, P0, rtol=1e-14)


def test_the_enthalpy_rule_keeps_the_mass_until_all_of_H_v_is_taken_up():
    sim = _block(20e-6, 3, 3, evaporation="enthalpy")
    p = sim.particles
    par = sim.params_table[0]
    p.h[:] = en.h_evap_start(par) + 0.9 * par[en.H_V]
    p.h[0] = en.h_evap_end(par) + 1.0
    m = p.m.copy()
    step = PhaseChangeStep(sim)
    assert step(sim) == 1 and np.array_equal(sim.particles.m, m[1:])
    assert step.evaporated_mass == m[0]


def test_a_remnant_goes_to_its_nearest_neighbour_and_is_deleted():
    sim = _block(20e-6, 3, 3)
    p = sim.particles
    par = sim.params_table[0]
    h0, H_v = en.h_evap_start(par), par[en.H_V]
    p.h[:] = h0 - 1e5
    i = 13                                      # the centre of the 3 x 3 x 3 block
    p.h[i] = h0 + (1.0 - 0.5 * MIN_VOLUME_FRACTION) * H_v   # 97.5 % evaporates now
    x_i = p.x[i].copy()
    m_i, m_j, hj = p.m[i], p.m[0], p.h[0]      # all others alike
    E0, M0 = float(np.sum(p.m * p.h)), float(p.m.sum())
    step = PhaseChangeStep(sim)
    assert step(sim) == 1
    p = sim.particles
    k = int(np.argmax(p.m))                     # the one that took the rest: a nearest one
    assert np.linalg.norm(p.x[k] - x_i) == pytest.approx(sim.dx, rel=1e-12)
    assert np.count_nonzero(p.m != m_j) == 1
    rest = m_i * 0.5 * MIN_VOLUME_FRACTION
    assert p.m[k] == pytest.approx(m_j + rest, rel=1e-12)
    assert p.h[k] == pytest.approx((m_j * hj + rest * h0) / (m_j + rest), rel=1e-12)
    # the rest is liquid, not vapour: only the 97.5 % are booked, with their latent heat
    assert step.evaporated_mass == pytest.approx(m_i - rest, rel=1e-12)
    assert float(p.m.sum()) + step.evaporated_mass == pytest.approx(M0, rel=1e-14)
    assert float(np.sum(p.m * p.h)) + step.evaporated_energy == pytest.approx(E0, rel=1e-13)


def test_heating_limit_counts_vapour_mass_on_the_plateau():
    sim = _block(20e-6, 3, 3)
    p = sim.particles
    par = sim.params_table[0]
    p.h[:] = en.h_evap_start(par)
    p.m[:] *= 0.1                                # a tenth of each particle is left
    sim.dh[:] = 1e12
    lim_mass = HeatingLimit(sim.params_table, evaporation="mass_flux").dt_limit(sim)
    lim_h = HeatingLimit(sim.params_table).dt_limit(sim)
    # at most 10 % of the initial mass per step: 0.1 H_v / (0.1 dh)
    assert lim_mass == pytest.approx(0.1 * par[en.H_V] / (0.1 * 1e12), rel=1e-12)
    assert lim_h == pytest.approx(0.1 * min(par[en.H_F], 100 * par[en.C_S]) / 1e12, rel=1e-12)


def _ablate(dx, q, t_end, nx=3, nz=None):
    """Column nx² × nz under a constant absorbed flux q [W/m²] on its top, melt motion off.

    The flux comes in through the heat sources of the coupling (eqs. 8–10, one source of area
    dx² per column of particles at the top surface, reach 1 dx, following the beam down as
    the runner does) and is redeposited whenever particles are deleted. Returns the times and
    the evaporated mass after each step, and the simulation."""
    nz = nz or int(round(1.2e-3 / dx))
    sim = _block(dx, nx, nz)
    # the scene's own terms: the heating limit and the phase change (mass-flux evaporation)
    assert sim.term("heating_limit").mass_flux
    step = sim.term("phase_change").step
    c = (np.arange(nx) + 0.5) * dx
    cent = np.array([[a, b, -0.5 * dx] for a in c for b in c])
    areas = np.full(len(cent), dx * dx)
    inten = np.full(len(cent), q)

    def heat():
        p = sim.particles
        qs = np.zeros(p.n)
        r = deposit(cent, areas, inten, p.x, p.m, p.rho, np.ones(p.n, dtype=np.bool_), qs,
                    min_reach=dx, follow=np.array([0.0, 0.0, -1.0]))
        assert r.lost_W == 0.0 and r.deposited_W == pytest.approx(q * (nx * dx) ** 2, rel=1e-12)
        sim.set_heat_source(qs)

    heat()
    t, M = [0.0], [0.0]
    E0 = float(np.sum(sim.particles.m * sim.particles.h))
    E_in = 0.0
    while sim.t < t_end:
        p = sim.particles
        P = float(np.dot(p.m, p.q_source))
        dt = sim.step(t_limit=t_end)
        E_in += P * dt
        if step(sim):
            heat()
        t.append(sim.t)
        M.append(step.evaporated_mass)
    p = sim.particles
    E = float(np.sum(p.m * p.h)) + step.evaporated_energy
    assert E == pytest.approx(E0 + E_in, rel=1e-11)          # the book closes
    return np.array(t), np.array(M), sim, step


@pytest.fixture
def one_thread():
    """One numba thread, as the runner uses below 20 000 particles (parallel start-up costs
    more than it gains on a few hundred)."""
    n = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(n)


@pytest.mark.parametrize("dx", [40e-6, 25e-6])
def test_column_ablates_at_the_steady_speed_of_the_energy_balance(dx, one_thread):
    q = 2e10  # W/m²
    mat = load_material("iron")
    par = en.thermo_params_table([mat])[0]
    rho = mat.rho_s
    v_ref = q / (rho * (en.h_evap_start(par) - mat.c_s * 300.0 + par[en.H_V]))   # 0.33 m/s
    t_end = 0.4e-3 / v_ref          # 0.4 mm ablated
    t, M, sim, step = _ablate(dx, q, t_end)
    A = (3 * dx) ** 2
    late = t > 0.5 * t_end          # past the start-up (a/v² ≈ 0.1 ms)
    slope = np.polyfit(t[late], M[late], 1)[0]
    v = slope / (rho * A)
    assert v == pytest.approx(v_ref, rel=0.05)
    assert step.evaporated_count > 0
    # the vapour took its latent heat with it
    assert step.evaporated_energy >= en.h_evap_end(par) * step.evaporated_mass * (1 - 1e-12)
