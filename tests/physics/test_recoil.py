"""sph_server.surface.recoil: eq. 5 root against an independent bracketed root, reference table,
existence threshold, extreme inputs, eq. 4 and its Δt dependence."""

import math
import time

import numpy as np
import pytest
from scipy.optimize import brentq, minimize_scalar

from sph_server.heat import enthalpy as en
from sph_server.base.materials import load_material
from sph_server.surface.recoil import (K_B, P_ATM, evaporation_power, existence_threshold,
                               recoil_params, surface_state, surface_state_kernel)

FE, AL = load_material("iron"), load_material("aluminium")


def f_eq5(T, flux, mat, p_a):
    """Paper eq. 5 written out independently, with Q_s/(A H_v) = flux [kg/(m² s)]."""
    return (p_a / P_ATM + flux / P_ATM * np.sqrt(np.pi * K_B * T / (2 * mat.m_v))
            - np.exp(mat.m_v * mat.H_v / K_B * (1 / mat.T_vap - 1 / T)))


def smallest_root_by_scan(flux, mat, p_a):
    """First + -> - sign change of eq. 5 on a fine log scan, refined by brentq; None if none."""
    T = np.geomspace(30.0, 3e6, 200001)
    f = f_eq5(T, flux, mat, p_a)
    idx = np.flatnonzero((f[:-1] > 0) & (f[1:] <= 0))
    if idx.size == 0:
        return None
    i = idx[0]
    return brentq(lambda x: f_eq5(x, flux, mat, p_a), T[i], T[i + 1], xtol=1e-12, rtol=1e-14)


@pytest.mark.validation
@pytest.mark.parametrize("mat", [FE, AL], ids=["iron", "aluminium"])
@pytest.mark.parametrize("p_a", [P_ATM, 0.1 * P_ATM, 1e-3 * P_ATM, 0.0], ids=["1atm", "0.1atm", "1e-3atm", "vacuum"])
def test_smallest_root_against_bracketed_scan(mat, p_a):
    fluxes = np.geomspace(1e-3, 1e7, 31)
    area = 2.5e-11
    T_s, p_s, conv = surface_state(fluxes * mat.H_v * area, area, mat, p_a)
    assert np.all(np.isfinite(T_s)) and np.all(np.isfinite(p_s))
    n_root = 0
    for j, T, p, c in zip(fluxes, T_s, p_s, conv):
        ref = smallest_root_by_scan(j, mat, p_a)
        assert c == (ref is not None), (j, c, ref)
        if ref is None:
            continue
        n_root += 1
        assert T == pytest.approx(ref, rel=1e-9)
        assert p == pytest.approx(j * math.sqrt(math.pi * K_B * ref / (2 * mat.m_v)), rel=1e-9)  # eq. 2
        # eq. 3 holds at the solution
        assert p_a + p == pytest.approx(P_ATM * math.exp(mat.m_v * mat.H_v / K_B * (1 / mat.T_vap - 1 / T)), rel=1e-8)
    assert 25 <= n_root < fluxes.size   # the largest fluxes (1e7) have no root


# physics_data.md §3.2 reference table (calc_recoil.py), 1 atm: q [W/m²] -> Fe (T_s, p_s), Al (T_s, p_s)
TABLE = [
    (1e7, 3137.3, 1.41e3, 2794.3, 1.07e3),
    (1e8, 3165.7, 1.41e4, 2814.3, 1.07e4),
    (3e8, 3220.9, 4.28e4, 2854.4, 3.24e4),
    (1e9, 3363.6, 1.46e5, 2963.8, 1.10e5),
    (3e9, 3602.7, 4.52e5, 3159.1, 3.40e5),
    (1e10, 3995.1, 1.59e6, 3494.8, 1.19e6),
    (3e10, 4483.0, 5.04e6, 3921.3, 3.79e6),
    (1e11, 5204.1, 1.81e7, 4558.2, 1.36e7),
]


@pytest.mark.validation
def test_reference_table_physics_data_3_2():
    q = np.array([r[0] for r in TABLE])
    for mat, cT, cp in ((FE, 1, 2), (AL, 3, 4)):
        T_s, p_s, conv = surface_state(q, 1.0, mat, P_ATM)
        assert conv.all()
        for row, T, p in zip(TABLE, T_s, p_s):
            assert T == pytest.approx(row[cT], abs=0.06)
            assert p == pytest.approx(row[cp], rel=6e-3)


@pytest.mark.parametrize("p_a", [P_ATM, 1e-3 * P_ATM, 0.0])
def test_existence_threshold_is_exact(p_a):
    """converged flips exactly at the analytic threshold b*, which is where min_T f = 0."""
    B = FE.m_v * FE.H_v / K_B
    b_star, T_star = existence_threshold(B, FE.T_vap, p_a / P_ATM)
    flux_star = b_star * P_ATM / math.sqrt(math.pi * K_B / (2 * FE.m_v))
    # independent: minimum of f over T (bounded search around the tangency) is zero at flux*
    for factor, sign in ((1 - 1e-4, -1), (1 + 1e-4, +1)):
        res = minimize_scalar(lambda T: f_eq5(T, flux_star * factor, FE, p_a),
                              bounds=(0.3 * T_star, 3 * T_star), method="bounded",
                              options={"xatol": 1e-3})
        assert np.sign(res.fun) == sign
        assert res.x == pytest.approx(T_star, rel=0.02)
    if p_a == P_ATM:   # issue 5: a root up to ~1e6 kg/(m² s), none at 1e7
        assert 1e6 < flux_star < 1e7
        assert flux_star == pytest.approx(6.546e6, rel=1e-3)
    q = flux_star * FE.H_v * np.array([1 - 1e-9, 1 + 1e-9])
    T_s, p_s, conv = surface_state(q, 1.0, FE, p_a)
    assert list(conv) == [True, False]
    # continuity across the threshold (saturation rule)
    assert T_s[1] == pytest.approx(T_s[0], rel=1e-3) and p_s[1] == pytest.approx(p_s[0], rel=1e-3)


def test_monotone_and_saturating_in_q():
    q = np.geomspace(1e-6, 1e16, 4001)
    T_s, p_s, conv = surface_state(q, 1.0, FE, P_ATM)
    assert np.all(np.diff(T_s) >= -1e-9 * T_s[1:]) and np.all(np.diff(p_s) >= -1e-9 * p_s[1:])
    rp = recoil_params(FE, P_ATM)
    assert np.all(T_s[~conv] == rp[6])                 # saturated at T*
    assert conv[0] and not conv[-1]
    assert np.all(np.diff(conv.astype(int)) <= 0)      # one switch from True to False


def test_extreme_inputs_finite_and_bad_inputs_rejected():
    q = np.array([0.0, -5.0, 1e-300, 5e-324, 1e-30, 1.0, 1e30, 1e300, 1.7e308])
    for p_a in (P_ATM, 0.0, 10 * P_ATM):
        T_s, p_s, conv = surface_state(q, 1e-10, FE, p_a)
        assert np.all(np.isfinite(T_s)) and np.all(np.isfinite(p_s)) and np.all(p_s >= 0)
        assert p_s[0] == 0.0 and p_s[1] == 0.0
        T_sat = 0.0 if p_a == 0 else 1 / (1 / FE.T_vap - K_B * math.log(p_a / P_ATM) / (FE.m_v * FE.H_v))
        assert T_s[0] == pytest.approx(T_sat, rel=1e-12) and conv[0] == (p_a > 0)
        assert not conv[-1]
    assert surface_state(0.0, 1.0, FE, P_ATM)[0] == pytest.approx(FE.T_vap, rel=1e-12)
    for bad in (np.nan, np.inf, -np.inf):
        with pytest.raises(ValueError, match="q_s"):
            surface_state(np.array([1.0, bad]), 1.0, FE, P_ATM)
    with pytest.raises(ValueError, match="area"):
        surface_state(np.array([1.0, 2.0]), np.array([1.0, 0.0]), FE, P_ATM)
    with pytest.raises(ValueError, match="area"):
        surface_state(1.0, np.nan, FE, P_ATM)
    for p_bad in (-1.0, np.nan, 1e30):
        with pytest.raises(ValueError):
            surface_state(1.0, 1.0, FE, p_bad)


def test_kernel_matches_python_version_and_is_fast():
    rng = np.random.default_rng(3)
    n = 100_000
    area = rng.uniform(0.5e-10, 2e-10, n)
    q = 10 ** rng.uniform(-3, 7.5, n) * FE.H_v * area
    rp = recoil_params(FE, P_ATM)
    T, p, c = np.empty(n), np.empty(n), np.empty(n, np.bool_)
    surface_state_kernel(q[:10], area[:10], rp, T[:10], p[:10], c[:10])   # compile
    t0 = time.perf_counter()
    surface_state_kernel(q, area, rp, T, p, c)
    elapsed = time.perf_counter() - t0
    print(f"surface_state_kernel: {n} elements in {elapsed*1e3:.1f} ms")
    assert elapsed < 1.0
    m = 200
    Tp, pp, cp = np.empty(m), np.empty(m), np.empty(m, np.bool_)
    surface_state_kernel.py_func(q[:m], area[:m], rp, Tp, pp, cp)
    assert np.allclose(Tp, T[:m], rtol=1e-12) and np.allclose(pp, p[:m], rtol=1e-12)
    assert np.array_equal(cp, c[:m])


def test_shapes_are_kept():
    q = np.full((3, 4), 1e-3)
    T, p, c = surface_state(q, 1e-10, FE, P_ATM)
    assert T.shape == p.shape == c.shape == (3, 4) and c.dtype == np.bool_


def test_evaporation_power_eq4_and_its_dt_stiffness():
    params = en.thermo_params(FE)
    h0 = en.h_evap_start(params)
    h = np.array([h0 - 1e5, h0, h0 + 1e5, h0 + 2 * FE.H_v])
    m = np.full(4, 7e-12)
    Q = evaporation_power(h, m, 1e-8, params)
    assert np.array_equal(Q, [0.0, 0.0, 1e5 * 7e-12 / 1e-8, FE.H_v * 7e-12 / 1e-8])
    # eq. 4: Q_s ∝ m/Δt for a given excess enthalpy
    assert np.allclose(evaporation_power(h, m, 1e-9, params), 10 * Q, rtol=1e-14)
    with pytest.raises(ValueError, match="dt"):
        evaporation_power(h, m, 0.0, params)


def test_eq4_returns_the_accumulated_excess():
    """A particle absorbing P [W] in the evaporation range: eq. 4 returns the accumulated
    n P after n steps (the reason RecoilPressure's default is the rate form m max(dh/dt, 0),
    tested in test_recoil_force.py)."""
    params = en.thermo_params(FE)
    m, P = 7e-12, 1e-3
    for dt in (1e-9, 1e-8, 1e-7):
        h = np.array([en.h_evap_start(params) + 1.0])
        Qs_eq4 = []
        for step in range(5):
            h += P * dt / m
            Qs_eq4.append(evaporation_power(h, np.array([m]), dt, params)[0])
        assert np.allclose(Qs_eq4, P * np.arange(1, 6) + 1.0 * m / dt, rtol=1e-6)


def test_safeguard_needed_where_plain_newton_from_T_v_fails():
    """Issue 5: plain Newton (eqs. 6-7) from T_v leaves T > 0 at q >= 3e10 W/m² for iron;
    the safeguarded solver still returns the bracketed root."""
    from sph_server.surface.recoil import eq5
    rp = recoil_params(FE, P_ATM)
    for q in (3e10, 1e11, 1e12):
        b = rp[3] * q
        f, df = eq5(FE.T_vap, b, rp)
        assert FE.T_vap - f / df <= 0.0          # the first plain Newton step is unphysical
        T_s, _, conv = surface_state(np.array([q]), 1.0, FE, P_ATM)
        ref = smallest_root_by_scan(q / FE.H_v, FE, P_ATM)
        assert conv[0] and T_s[0] == pytest.approx(ref, rel=1e-9)
