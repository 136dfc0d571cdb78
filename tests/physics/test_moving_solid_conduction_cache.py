"""The conduction of a moving (elastic) solid on a lagged configuration (``[solver]
solid_conduction_tolerance = tau``; ``sph_server.heat.conduction_cache.follow_lagged``).

Checked here:

* tau unset and 0 are the same run; the sum the term computes itself with the key on
  (``heat_rates_listed``) is, on the same inputs, the melt loop's conduction sum and
  ``heat_rates`` bit for bit;
* with tau > 0 the term's rate is, to the last bit, the exact sum (every plane,
  normalisation and pair computed afresh) on the lagged configuration, which stays within
  tau dx and tau rho of the live one;
* a heated free elastic block that expands by ~0.06 dx: its temperature field against the
  exact-geometry run within the admitted error (3.75 tau of what conduction changed,
  ``conduction_cache``'s module docstring) and the error falling as tau is halved twice;
* energy: the listed pairs' weights are pairwise the same both ways (r^2, F and the mirror
  terms bit for bit) and the conduction sum conserves energy to round-off, also where a
  pair's mirror depth is zero in exact arithmetic (two particles of a wall block's edge, as
  in the tiny weld: ``mirror_pair_symmetric``) (the block, and a melting elastic plate, whose enthalpy
  book closes too); a resume from ``state()`` is bit for bit.

(The key off was also checked against the code before it, on the melt-pool plate of
``test_elastic_substeps`` over 60 steps: every array of ``state()`` the same bits.)
"""

from __future__ import annotations

import numpy as np
import pytest

from sph_server.base.scene import SceneError
from sph_server.fluid.boundary import wall_temperatures
from sph_server.fluid.wcsph import fluid_rates
from sph_server.heat.conduction_cache import heat_rates_listed
from sph_server.heat.heat_conduction import (heat_rates, laplacian_normalisation, mirror_pair,
                                             mirror_pair_symmetric, surface_planes)
from sph_server.heat.phase_change import PhaseChangeStep
from sph_server.solver.simulation import Simulation
from sph_server.terms import Rates

from tests.physics.test_elastic_substeps import melt_pool_plate
from tests.physics.test_elastic_in_simulation import DX, IRON, one_thread, scene, solid_box  # noqa: F401

#: Wendland C2's |d ln F / dq| at the nearest neighbour (q = 1/1.3) times the largest change
#: of a pair's q, 2 tau dx / h: the relative error of a pair weight per unit tau
#: (``conduction_cache`` module docstring)
PAIR_ERROR_PER_TAU = 1.5 / (1.0 - 0.5 / 1.3) * 2.0 / 1.3


def _melt_pool_plate(tau=None):
    """``test_elastic_substeps.melt_pool_plate`` with ``solid_conduction_tolerance = tau``
    (None: unset): a free 16 x 6 iron plate whose top-centre 4 x 2 particles melt."""
    keys = {} if tau is None else {"solid_conduction_tolerance": tau}
    return melt_pool_plate(solver_keys=keys)[0]


def _conduction_rate(sim):
    """The conduction term's dh (W/kg) at the state now, on its own (an extra evaluation of
    the term alone: at an unchanged state it changes none of its numbers)."""
    p = sim.particles
    r = Rates(np.zeros_like(p.x), np.zeros(p.n), np.zeros(p.n), sim.dS, False)
    sim.term("conduction").add_rates(sim, r)
    return r.dh


def _exact_rate(sim, x, rho_geo):
    """The conduction sum with every plane, wall temperature and normalisation computed
    afresh at positions ``x`` and geometry densities ``rho_geo``, every pair from the list
    (the mirror terms in the pair's one order, ``mirror_pair_symmetric``, as the term
    computes them with the key on)."""
    p = sim.particles
    n = p.n
    plane_n, plane_d = np.empty((n, sim.dim)), np.empty(n)
    surface_planes(x, p.m, rho_geo, p.heat_bc, sim.nbr_start, sim.nbr_idx, sim.h, sim.kernel,
                   sim.w_norm, plane_n, plane_d)
    T = np.empty(n)
    wall_temperatures(x, p.m, rho_geo, p.T, p.heat_bc, sim.nbr_start, sim.nbr_idx, sim.h,
                      sim.kernel, sim.w_norm, T)
    c = np.empty(n)
    laplacian_normalisation(x, p.m, rho_geo, p.heat_bc, plane_n, plane_d, sim.nbr_start,
                            sim.nbr_idx, sim.h, sim.kernel, sim.w_norm, c)
    e1, ei = np.zeros(0), np.zeros(0, dtype=np.int32)
    out = np.empty(n)
    heat_rates_listed(x, p.m, p.rho, rho_geo, T, sim.k, p.heat_bc, plane_n, plane_d, c,
                      sim.nbr_start, sim.nbr_idx, sim.h, sim.kernel, sim.w_norm,
                      np.zeros(0, dtype=np.int8), np.zeros(1, dtype=np.int64), ei, e1, e1, ei,
                      e1, e1, e1, out, True)
    return out


def test_scene_key_is_validated():
    for bad in (-0.01, 0.3, float("nan")):
        with pytest.raises(SceneError, match="solid_conduction_tolerance"):
            scene([solid_box(4, 4)], solver={"solid_conduction_tolerance": bad})
    with pytest.raises(SceneError, match="solid_conduction_tolerance.*elastic"):
        scene([solid_box(4, 4)], {"solid": "rigid", "heat_conduction": True},
              solver={"solid_conduction_tolerance": 0.05})
    for bad in (0.0, 0.3):
        with pytest.raises(SceneError, match="solid_conduction_density_tolerance"):
            scene([solid_box(4, 4)], solver={"solid_conduction_tolerance": 0.05,
                                             "solid_conduction_density_tolerance": bad})
    with pytest.raises(SceneError, match="density_tolerance.*needs solid_conduction_tolerance"):
        scene([solid_box(4, 4)], solver={"solid_conduction_density_tolerance": 0.01})
    sim = Simulation.from_scene(scene([solid_box(4, 4)], {"heat_conduction": True},
                                      solver={"solid_conduction_tolerance": 0.05,
                                              "solid_conduction_density_tolerance": 0.005}))
    assert (sim.term("conduction").tau, sim.term("conduction").tau_rho) == (0.05, 0.005)


def test_tolerance_unset_and_zero_are_the_same_run():
    """tau = 0 is the default: the melt's loop sums the conduction as before (fused), and a
    melting elastic plate's 40 steps are the same bits with the key unset and at 0."""
    runs = []
    for tau in (None, 0.0):
        sim = _melt_pool_plate(tau)
        cond = sim.term("conduction")
        assert not cond.lag and cond.fused and sim.term("fluid").conduction is cond
        phase = PhaseChangeStep(sim)
        for _ in range(40):
            sim.step()
            phase(sim)
        runs.append(sim.state())
    assert np.count_nonzero(runs[0]["particle_phase"]) > 0  # the spot melted
    assert runs[0].keys() == runs[1].keys() and "conduction_x_lagged" not in runs[0]
    for key in runs[0]:
        assert np.array_equal(runs[0][key], runs[1][key]), key


def test_listed_sum_is_the_melt_loops_and_heat_rates_bit_for_bit():
    """On a 3D rigid plate with a melt on it (its far rows' pairs listed, the melt's rows
    and their neighbours from the list), ``heat_rates_listed`` with ``rho_geo = rho`` gives
    the ``out_dh`` of ``fluid_rates`` bit for bit, and with no listed pairs that of
    ``heat_rates``."""
    from tests.sph.test_rigid_rows import _heated, _scene

    sim = Simulation.from_scene(_scene(False))
    _heated(sim)
    for _ in range(5):
        sim.advance()
    cond = sim.term("conduction")
    p = sim.particles
    assert np.count_nonzero(cond.pairs[0]) > 0 and np.count_nonzero(sim.mobile) > 0
    n = p.n
    a, drho, dh_melt = np.empty((n, 3)), np.empty(n), np.empty(n)
    args = (sim.plane_n, sim.plane_d, sim.norm_c)
    fluid_rates(p.x, p.v, p.m, p.rho, sim.rho_eff, p.p, sim.v_visc, sim.mobile, sim.nbr_start,
                sim.nbr_idx, sim.h, sim.kernel, sim.w_norm, sim.c0, sim.alpha, sim.nu,
                sim.delta, sim.gravity, sim.rho0, sim.B, sim.gamma, True, cond.T, sim.k,
                p.heat_bc, *args, *cond.pairs, a, drho, dh_melt)
    dh_listed = np.empty(n)
    heat_rates_listed(p.x, p.m, p.rho, p.rho, cond.T, sim.k, p.heat_bc, *args, sim.nbr_start,
                      sim.nbr_idx, sim.h, sim.kernel, sim.w_norm, *cond.pairs, dh_listed)
    assert np.array_equal(dh_listed, dh_melt)
    e1, ei = np.zeros(0), np.zeros(0, dtype=np.int32)
    none = (np.zeros(0, dtype=np.int8), np.zeros(1, dtype=np.int64), ei, e1, e1, ei, e1, e1, e1)
    heat_rates_listed(p.x, p.m, p.rho, p.rho, cond.T, sim.k, p.heat_bc, *args, sim.nbr_start,
                      sim.nbr_idx, sim.h, sim.kernel, sim.w_norm, *none, dh_listed)
    dh_ref = np.empty(n)
    heat_rates(p.x, p.m, p.rho, cond.T, sim.k, p.heat_bc, *args, sim.nbr_start, sim.nbr_idx,
               sim.h, sim.kernel, sim.w_norm, dh_ref)
    assert np.array_equal(dh_listed, dh_ref)
    assert np.max(np.abs(dh_ref)) > 0.0


def _heated_block(tau, conduction=True, nx=20, ny=10, dT=1000.0, t_end=0.2):
    """A free 20 x 10 iron block (dx = 1 mm) whose left 30 % is heated by dT over t_end:
    it expands by up to ~0.06 dx while its heat flows right.  Mass scaling 1e6 (its statics
    unchanged) and ~60 substeps per step make the 0.2 s of conduction 60 steps; dt is held
    to t_end / 60 so that every run takes the same steps.  Returns (T (n,) K, max
    displacement / dx, the simulation), T by the particles' initial order."""
    solver = {"solid_substeps": "auto", "solid_mass_scaling": 1e6, "dt_max": t_end / 60}
    if tau:
        solver["solid_conduction_tolerance"] = tau
    sim = Simulation.from_scene(scene([solid_box(nx, ny)],
                                      {"solid_viscosity": 1.0, "heat_conduction": conduction},
                                      solver=solver))
    p = sim.particles
    x0 = p.x.copy()
    sim.set_heat_source(np.where(p.x[:, 0] < 0.3 * nx * DX, IRON.c_s * dT / t_end, 0.0))
    ids = np.arange(p.n)
    sim.add_permute_listener(lambda order: ids.__setitem__(slice(None), ids[order]))
    sim.advance_to(t_end)
    T, x = np.empty(p.n), np.empty_like(p.x)
    T[ids], x[ids] = p.T, p.x
    return T, float(np.abs(x - x0).max()) / DX, sim


def test_lagged_block_is_the_exact_sum_on_its_lagged_configuration():
    """At the end of the heated block with tau = 0.01: the lagged configuration lies within
    tau dx and tau rho of the particles, it differs from them (the solid moved), rows
    followed their particles and rows kept listed pairs, and the term's conduction rate
    is the exact sum on the lagged configuration to the last bit — and not the one on the
    live positions, from which it differs by less than the admitted 3.75 tau; the sum
    conserves energy (sum m dh = 0 to round-off) and the listed pairs are the same both
    ways."""
    tau = 0.01
    _, disp, sim = _heated_block(tau)
    cond = sim.term("conduction")
    p = sim.particles
    assert cond.lag and not cond.fused and disp > 4 * tau
    assert cond.n_followed > 0 and np.count_nonzero(cond.pairs[0]) > 0
    dh = _conduction_rate(sim)
    assert np.all(np.linalg.norm(p.x - cond.x_geo, axis=1) <= tau * DX)
    assert np.all(np.abs(p.rho - cond.rho_geo) <= tau * cond.rho_geo)
    assert np.any(p.x != cond.x_geo)
    assert np.array_equal(dh, _exact_rate(sim, cond.x_geo, cond.rho_geo))
    live = _exact_rate(sim, p.x, p.rho)
    assert not np.array_equal(dh, live)
    assert np.max(np.abs(dh - live)) < PAIR_ERROR_PER_TAU * tau * np.max(np.abs(live))
    # energy: the sum stays antisymmetric, pair by pair in the listed weights too
    assert abs(np.sum(p.m * dh)) < 1e-13 * np.sum(p.m * np.abs(dh))
    assert _listed_pairs_are_symmetric(cond) > 100


@pytest.mark.validation
def test_lagged_block_temperature_converges_to_the_exact_geometry():
    """The heated block's temperature field with tau = 0.02, 0.01, 0.005 against the run with
    the live positions: within ``PAIR_ERROR_PER_TAU`` tau (3.75 tau) of the largest change
    conduction made (the exact run against one without conduction, ~294 K), and the error
    at least 25 % smaller at each halving of tau (measured: 9.8e-3, 5.9e-3, 2.2e-3 of it)."""
    T_exact, disp, _ = _heated_block(0.0)
    T_none, _, _ = _heated_block(0.0, conduction=False)
    change = np.max(np.abs(T_exact - T_none))
    assert change > 100.0 and disp > 0.05
    errors = []
    for tau in (0.02, 0.01, 0.005):
        T, _, sim = _heated_block(tau)
        assert sim.term("conduction").n_followed > 0
        err = np.max(np.abs(T - T_exact)) / change
        assert 0.0 < err < PAIR_ERROR_PER_TAU * tau, (tau, err)
        errors.append(err)
    assert errors[1] < 0.75 * errors[0] and errors[2] < 0.75 * errors[1], errors


def _listed_pairs_are_symmetric(cond):
    """Every listed pair in use whose partner row's list is in use too holds the same r^2
    and F in both rows' lists, and the same mirror terms, bit for bit (the lagged path
    evaluates them in the pair's one order, ``mirror_pair_symmetric``); returns the count
    checked."""
    use, start, pj, pF, pr2, pm, mf, mF, mr2 = cond.pairs
    checked = 0
    for i in np.flatnonzero(use):
        for kk in range(start[i], start[i + 1]):
            j = pj[kk]
            if j == i or not use[j]:
                continue
            back = start[j] + np.flatnonzero(pj[start[j]:start[j + 1]] == i)
            assert back.size == 1
            b = back[0]
            assert pF[kk] == pF[b] and pr2[kk] == pr2[b]
            assert (pm[kk] < 0) == (pm[b] < 0)
            if pm[kk] >= 0:
                assert (mf[pm[kk]], mF[pm[kk]], mr2[pm[kk]]) == (mf[pm[b]], mF[pm[b]],
                                                                 mr2[pm[b]])
            checked += 1
    return checked


def test_melting_plate_conserves_energy_with_the_lagged_conduction():
    """The melting elastic plate with tau = 0.01 for 100 steps (its melt pushes the free
    plate about: its rows follow their particles every few steps, none keeps listed pairs):
    the enthalpy gain is the deposited sum of dt m q to 1e-12, and at the end the conduction
    sum alone has sum m dh = 0 to 1e-13 of sum m |dh|."""
    sim = _melt_pool_plate(0.01)
    cond = sim.term("conduction")
    assert cond.lag and sim.term("fluid").conduction is None
    p = sim.particles
    phase = PhaseChangeStep(sim)
    H0 = np.sum(p.m * p.h)
    deposited = 0.0
    for _ in range(100):
        dt = sim.step()
        deposited += dt * np.sum(p.m * p.q_source)
        phase(sim)
    assert np.count_nonzero(sim.mobile) >= 4 and cond.n_followed > 0
    gain = np.sum(p.m * p.h) - H0
    assert abs(gain - deposited) < 1e-12 * deposited, (gain, deposited)
    dh = _conduction_rate(sim)
    assert abs(np.sum(p.m * dh)) < 1e-13 * np.sum(p.m * np.abs(dh))


def test_resume_with_the_lagged_conduction_is_bit_for_bit():
    """The melting plate with tau = 0.01, stopped after 30 steps and resumed from ``state()``
    (which holds the lagged configuration), follows the uninterrupted run to the last bit
    for 30 more."""
    sim = _melt_pool_plate(0.01)
    for _ in range(30):
        sim.step()
    state = {k: np.copy(v) for k, v in sim.state().items()}
    assert "conduction_x_lagged" in state
    stats = sim.stats.as_dict()
    for _ in range(30):
        sim.step()
    resumed = Simulation.from_state(sim.scene, state, stats)
    for _ in range(30):
        resumed.step()
    a, b = sim.state(), resumed.state()
    assert a.keys() == b.keys()
    for key in a:
        assert np.array_equal(a[key], b[key]), key


def _wall_edge_pair():
    """Two particles of the tiny weld's wall (``benchmarks/elastic_weld.py --scene tiny3``,
    tau = 0.05, t = 101.4 us: ``docs/results.md``, issue 17, ninth pass), as the lagged
    conduction saw them: one on the block's -x face, (-5.5, -3.5, -7.5) dx, the other on its
    bottom face, (-3.5, -2.5, -8.5) dx, r = 6^(1/2) dx, their planes as computed then
    (normals -x and -z to 1e-16, d = dx/2).  The first lies on the pair's common plane in
    exact arithmetic (normal (-1, 0, -1)/2^(1/2) through the mean plane point).  Returns
    x (2, 3) m, m (2,) kg, rho (2,) kg/m^3, plane_n (2, 3), plane_d (2,) m, r2 m^2."""
    x = np.array([[-0.00022, -0.00014, -0.00030000000000000003],
                  [-0.00014, -9.999999999999999e-05, -0.00034]])
    plane_n = np.array([[-1.0, -1.1589964302186752e-16, 1.2085460438018382e-16],
                        [-1.3737473607371176e-16, -8.297802850089973e-18, -1.0]])
    plane_d = np.array([2.0000000000000025e-05, 2.0000000000000022e-05])
    rho = np.full(2, 7874.0)
    m = np.full(2, 5.039360000000001e-10)
    r2 = float(np.sum((x[0] - x[1]) ** 2))
    return x, m, rho, plane_n, plane_d, r2


def test_mirror_term_at_a_zero_depth_is_the_same_in_both_rows():
    """At the wall edge pair, ``mirror_pair`` rounds the zero depth to opposite signs in
    the two rows (the defect: one row has a mirror term of weight ~0.7, the other none);
    ``mirror_pair_symmetric`` gives both rows, and both numberings of the rows, the same
    bits, and the mirror weight ``f = (a_i + a_j) / max(|a_i - a_j|, dx)`` = 2^(-1/2) with
    a = (0, 2^(-1/2) dx), r_m = r."""
    x, m, rho, pn, pd, r2 = _wall_edge_pair()
    forward = mirror_pair(x, m, rho, 0, 1, pn, pd, r2, 3)
    backward = mirror_pair(x, m, rho, 1, 0, pn, pd, r2, 3)
    assert (forward[0] > 0.0) != (backward[0] > 0.0)  # the premise: one row only
    both = {mirror_pair_symmetric(x, m, rho, 0, 1, pn, pd, r2, 3),
            mirror_pair_symmetric(x, m, rho, 1, 0, pn, pd, r2, 3),
            mirror_pair_symmetric(x[::-1].copy(), m, rho, 0, 1, pn[::-1].copy(), pd[::-1].copy(),
                                  r2, 3),
            mirror_pair_symmetric(x[::-1].copy(), m, rho, 1, 0, pn[::-1].copy(), pd[::-1].copy(),
                                  r2, 3)}
    assert len(both) == 1
    rm2, f = both.pop()
    if rm2 > 0.0:
        assert rm2 == pytest.approx(r2, rel=1e-12)
        assert f == pytest.approx(2.0 ** -0.5, rel=1e-12)


def test_lagged_sum_conserves_energy_at_a_zero_mirror_depth():
    """The conduction sum of the wall edge pair at 334 and 307 K (their temperatures then):
    with the mirror terms in each row's order, sum m dh is off by the one-row mirror term
    (~0.4 of the pair's flux); in the pair's one order (``symmetric_mirror``, the lagged
    path) sum m dh = 0 to round-off."""
    x, m, rho, pn, pd, _ = _wall_edge_pair()
    T = np.array([333.67095006, 307.06267818])
    k = np.array([76.59720834319282, 79.44429343487195])
    bc = np.zeros(2, dtype=np.int8)
    start = np.array([0, 2, 4], dtype=np.int64)
    idx = np.array([0, 1, 1, 0], dtype=np.int32)
    h = 1.3 * 4e-5
    from sph_server.base.kernels import WENDLAND_C2, kernel_sigma
    w = kernel_sigma(h, 3, WENDLAND_C2)
    e1, ei = np.zeros(0), np.zeros(0, dtype=np.int32)
    none = (np.zeros(0, dtype=np.int8), np.zeros(1, dtype=np.int64), ei, e1, e1, ei, e1, e1, e1)
    sums = []
    for symmetric in (False, True):
        dh = np.empty(2)
        heat_rates_listed(x, m, rho, rho, T, k, bc, pn, pd, np.ones(2), start, idx, h,
                          WENDLAND_C2, w, *none, dh, symmetric)
        assert dh[0] < 0.0 < dh[1]  # heat flows from the hotter to the colder
        sums.append(abs(np.sum(m * dh)) / np.sum(m * np.abs(dh)))
    assert sums[0] > 0.1  # the defect, before the fix
    assert sums[1] < 1e-15
