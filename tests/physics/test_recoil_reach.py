"""``[physics] recoil_reach_m``: the recoil force spread over a fixed physical distance
(sph_server.surface.recoil_spreading, _spread_pairs) — total force, pressure on a flat
surface, the radius search against the neighbour list, the symmetry planes, validation."""

import math

import numpy as np
import pytest

from sph_server.base.materials import load_material
from sph_server.base.scene import SceneError, scene_from_dict
from sph_server.heat.enthalpy import H_EV0, thermo_params_table
from sph_server.solver.simulation import Simulation
from sph_server.surface.recoil import surface_state
from sph_server.surface.recoil_pressure import RecoilPressure, check_reach
from sph_server.terms import Rates

Q_EV = 3e9        # W/m², absorbed and spent in evaporation
REGION = 4.0e-4   # side of the evaporating square, m


def _pool(dx, reach=None, lower=-5e-4, upper=5e-4, symmetry=None):
    """A liquid pool (x, y in [lower, upper]) × 3 dx on a wall whose top layer evaporates
    uniformly (Q_s = Q_EV dx² per particle) in the central REGION² square (|x|, |y| <
    REGION/2); the scene's recoil term with ``recoil_reach_m = reach``."""
    phys = {"fluid": True, "heat_conduction": True, "gravity": False, "phase_change": True,
            "recoil": True}
    if reach is not None:
        phys["recoil_reach_m"] = reach
    doc = {"name": "flat", "dim": 3, "end_time": 1e-3, "material": "iron", "physics": phys,
           "fluid": {"c0": 150.0, "rho0": 7874.0}, "solver": {"dx": dx},
           "box": [{"kind": "fluid", "lower": [lower, lower, -3 * dx], "upper": [upper, upper, 0.0],
                    "temperature": 3000.0},
                   {"kind": "wall", "lower": [lower, lower, -6 * dx], "upper": [upper, upper, -3 * dx]}]}
    if symmetry:
        doc["domain"] = {"symmetry": symmetry}
    sim = Simulation.from_scene(scene_from_dict(doc, "flat"))
    thermo = thermo_params_table([load_material("iron")])
    p = sim.particles
    evap = (p.x[:, 2] > -dx) & np.all(np.abs(p.x[:, :2]) < REGION / 2, axis=1)
    p.h[evap] = thermo[0, H_EV0]
    sim.refresh_neighbours()
    sim.refresh_masks()
    return sim


def _rates(sim, term=None):
    """The recoil term's accelerations (rows as the term sees them: real and ghost rows)."""
    term = term if term is not None else sim.term("recoil")
    if sim.ghosts is not None:
        sim.particles = sim.with_ghosts()
    p = sim.particles
    n_real = getattr(sim, "n_real", p.n)
    real = np.arange(p.n) < n_real
    evap = real & (p.x[:, 2] > -sim.dx) & np.all(np.abs(p.x[:, :2]) < REGION / 2, axis=1)
    dh = np.where(evap, Q_EV * sim.dx ** 2 / p.m, 0.0)
    a = np.zeros((p.n, 3))
    term.add_rates(sim, Rates(a, np.zeros(p.n), dh, np.zeros((0, 0, 0))))
    return term, a, evap


@pytest.mark.parametrize("dx", [50e-6, 25e-6])
def test_fixed_reach_total_force_is_sum_of_p_s_A(dx):
    # R = 150 µm: beyond the neighbour list at both dx (2h = 130 and 65 µm): the radius search
    R = 1.5e-4
    sim = _pool(dx, reach=R)
    assert R > sim.support
    term, a, evap = _rates(sim)
    p = sim.particles
    F = np.sum(p.m[:, None] * a, axis=0)
    # Σ_j f_j = Σ_i p_s,i A to round-off, along −z only
    assert -F[2] == pytest.approx(term.last_force_N, rel=1e-12)
    assert np.hypot(F[0], F[1]) < 1e-9 * abs(F[2])
    # and that is ∫ p_s dA of the uniform flux over the region, to the lattice's count
    _, p_s, conv = surface_state(Q_EV, 1.0, load_material("iron"), 101325.0)
    assert conv
    assert term.last_force_N == pytest.approx(p_s * np.count_nonzero(evap) * dx ** 2, rel=1e-9)
    # it reaches R beyond the evaporating square and no farther
    pushed = np.linalg.norm(a, axis=1) > 0
    dist = np.max(np.abs(p.x[:, :2]), axis=1) - REGION / 2
    assert dist[pushed].max() < R and dist[pushed].max() > R - 2 * dx


@pytest.mark.parametrize("dx, R", [(50e-6, 1.2e-4), (25e-6, 1.2e-4)])
def test_fixed_reach_gives_p_s_away_from_the_edge(dx, R):
    # dx = 50 µm: R < 2h, the neighbour list with W(r, R/2); dx = 25 µm: the radius search
    sim = _pool(dx, reach=R)
    term, a, evap = _rates(sim)
    p = sim.particles
    _, p_s, _ = surface_state(Q_EV, 1.0, load_material("iron"), 101325.0)
    inner = evap & np.all(np.abs(p.x[:, :2]) < REGION / 2 - R, axis=1)
    assert np.count_nonzero(inner) >= 4
    np.testing.assert_allclose(term.p_recoil[inner], p_s, rtol=1e-9)
    np.testing.assert_allclose(a[inner, 2], -p_s * dx ** 2 / p.m[inner], rtol=1e-9)
    # near the edge the pressure falls off over R, not over 2h: at dx = 25 µm a receiver
    # 2h (65 µm) outside the square still feels a share
    if R > sim.support:
        out = (p.x[:, 2] > -dx) & (np.max(np.abs(p.x[:, :2]), axis=1) > REGION / 2 + sim.support)
        assert np.any(term.p_recoil[out] > 0)


def test_radius_search_equals_the_neighbour_list():
    # R ≤ 2h: the list and the radius search see the same receivers; the sums differ only in
    # their order (round-off)
    dx, R = 25e-6, 6.0e-5
    sim = _pool(dx, reach=R, lower=-3e-4, upper=3e-4)
    assert R <= sim.support
    _, a_list, _ = _rates(sim)
    term = sim.term("recoil")
    term.radius_search_always = True
    _, a_search, _ = _rates(sim, term)
    term.radius_search_always = False
    assert np.any(a_list != 0)
    np.testing.assert_allclose(a_search, a_list, rtol=1e-12, atol=1e-12 * np.abs(a_list).max())


def test_reach_of_2h_is_the_default_bit_for_bit():
    dx = 50e-6
    sim0 = _pool(dx, lower=-3e-4, upper=3e-4)
    R = 2.0 * sim0.h        # 2 × 1.3 × 50e-6 = 1.3000000000000002e-4 in float64
    assert R == 1.3000000000000002e-4
    sim1 = _pool(dx, reach=R, lower=-3e-4, upper=3e-4)
    _, a0, _ = _rates(sim0)
    _, a1, _ = _rates(sim1)
    assert np.any(a0 != 0) and np.array_equal(a0, a1)
    # the decimal 1.3e-4 is one ulp short of 2h: a different h_R, not bit for bit
    sim2 = _pool(dx, reach=1.3e-4, lower=-3e-4, upper=3e-4)
    _, a2, _ = _rates(sim2)
    np.testing.assert_allclose(a2, a0, rtol=1e-12, atol=1e-12 * np.abs(a0).max())


def test_fixed_reach_with_symmetry_planes_is_the_full_body():
    # R beyond the ghost band (2h + skin): the mirror receivers come from the radius search
    dx, R, L = 50e-6, 2.5e-4, 5e-4
    full = _pool(dx, reach=R, lower=-L, upper=L)
    quarter = _pool(dx, reach=R, lower=0.0, upper=L, symmetry=["x", "y"])
    assert R > quarter.ghosts.band
    _, a_full, _ = _rates(full)
    _, a_q, _ = _rates(quarter)
    xf, xq = full.particles.x, quarter.particles.x[:quarter.n_real]
    # the quarter's rows among the full body's, by position
    key = {tuple(np.round(r / dx * 2).astype(int)): k for k, r in enumerate(xf)}
    rows = np.array([key[tuple(np.round(r / dx * 2).astype(int))] for r in xq])
    np.testing.assert_allclose(xf[rows], xq, atol=1e-12)
    a_ref = a_full[rows]
    assert np.count_nonzero(np.linalg.norm(a_ref, axis=1)) > 50
    np.testing.assert_allclose(a_q[:quarter.n_real], a_ref, rtol=1e-10,
                               atol=1e-10 * np.abs(a_ref).max())


@pytest.mark.parametrize("bad", [0.0, -1e-4, "1e-4", True, math.inf, math.nan])
def test_recoil_reach_key_is_validated(bad):
    doc = {"name": "x", "dim": 3, "end_time": 1e-3, "material": "iron",
           "physics": {"heat_conduction": True, "phase_change": True, "recoil": True,
                       "recoil_reach_m": bad},
           "fluid": {"c0": 150.0}, "solver": {"dx": 50e-6},
           "box": [{"kind": "solid", "lower": [0, 0, 0], "upper": [4e-4, 4e-4, 4e-4]}]}
    with pytest.raises(SceneError, match="recoil_reach_m"):
        scene_from_dict(doc, "x.toml")
    with pytest.raises(ValueError, match="recoil_reach_m"):
        check_reach(bad)


def test_recoil_reach_needs_the_particle_area():
    doc = {"name": "x", "dim": 3, "end_time": 1e-3, "material": "iron",
           "physics": {"heat_conduction": True, "phase_change": True, "recoil": True,
                       "recoil_area": "spot", "recoil_reach_m": 1e-4},
           "fluid": {"c0": 150.0}, "solver": {"dx": 50e-6},
           "laser": {"power_W": 1000.0, "spot_diameter_m": 2e-4},
           "box": [{"kind": "solid", "lower": [0, 0, 0], "upper": [4e-4, 4e-4, 4e-4]}]}
    with pytest.raises(SceneError, match="recoil_reach_m"):
        scene_from_dict(doc, "x.toml")
    mat = load_material("iron")
    with pytest.raises(ValueError, match="recoil_reach_m"):
        RecoilPressure([mat], thermo_params_table([mat]), area="spot", spot_radius_m=1e-4,
                       reach_m=1e-4)
    assert scene_from_dict({**doc, "physics": {**doc["physics"], "recoil_area": "particle"}},
                           "x.toml").physics.recoil_reach_m == 1e-4
