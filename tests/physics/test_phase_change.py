"""sph_server.heat.phase_change: transitions, deletion booking, energy conservation, Stefan melting."""

import dataclasses
import math

import numpy as np
import pytest
from numba import njit
from scipy.optimize import brentq
from scipy.special import erf, erfc

from sph_server.heat import enthalpy as en
from sph_server.base.materials import load_material
from sph_server.base.particles import KIND_WALL
from sph_server.heat.phase_change import apply_phase_change


def _arrays(h, material=None, kind=None, phase=None):
    n = h.size
    return dict(
        h=np.ascontiguousarray(h, dtype=np.float64), m=np.full(n, 2e-12),
        kind=np.zeros(n, np.int8) if kind is None else kind.astype(np.int8),
        material=np.zeros(n, np.int8) if material is None else material.astype(np.int8),
        T=np.empty(n), phase=np.zeros(n, np.int8) if phase is None else phase.astype(np.int8),
        n_transitions=np.zeros(n, np.int16), evaporated=np.zeros(n, np.bool_))


def _call(a, params):
    return apply_phase_change(a["h"], a["m"], a["kind"], a["material"], params, a["T"],
                              a["phase"], a["n_transitions"], a["evaporated"])


def test_transitions_with_hysteresis_and_deletion_booking():
    fe = load_material("iron")
    params = en.thermo_params_table([fe])
    p = params[0]
    h_sol, h_liq, h_ev1 = en.h_solidus(p), en.h_liquidus(p), en.h_evap_end(p)
    # solid in melting range, solid past melting, fluid in melting range, fluid below h_sol,
    # solid jumping past evaporation, wall far past evaporation
    h = np.array([h_sol + 0.5 * fe.H_f, h_liq + 1.0, h_sol + 0.5 * fe.H_f, h_sol - 1.0,
                  h_ev1 + 10.0, h_ev1 + 1e6])
    phase = np.array([0, 0, 1, 1, 0, 0])
    kind = np.array([0, 0, 0, 0, 0, KIND_WALL])
    a = _arrays(h, kind=kind, phase=phase)
    n_ev, m_ev, e_ev = _call(a, params)
    assert list(a["phase"]) == [0, 1, 1, 0, 1, 0]
    assert list(a["n_transitions"]) == [0, 1, 0, 1, 1, 0]
    assert list(a["evaporated"]) == [False, False, False, False, True, False]
    assert n_ev == 1 and m_ev == a["m"][4] and e_ev == a["m"][4] * h[4]
    assert np.array_equal(a["T"], [en.temperature_from_enthalpy(x, p) for x in h])
    # back and forth: each crossing counts once more
    a["h"][1] = h_sol - 5.0
    _call(a, params)
    a["h"][1] = h_liq + 5.0
    _call(a, params)
    assert a["n_transitions"][1] == 3 and a["phase"][1] == 1


def test_multi_material_rows_are_used():
    fe, al = load_material("iron"), load_material("aluminium")
    params = en.thermo_params_table([fe, al])
    h = np.array([1.45e6, 1.45e6])
    a = _arrays(h, material=np.array([0, 1]))
    _call(a, params)
    # 1.45 MJ/kg is solid iron (1747 K) but liquid aluminium
    assert a["T"][0] == pytest.approx(1.45e6 / fe.c_s) and a["phase"][0] == 0
    assert a["phase"][1] == 1 and a["T"][1] > al.T_liquidus


@njit(cache=False)  # test-local helper: no cache (module name differs under pytest)
def _exchange(h, m, params, T, dt_k, src, dst):
    """Pairwise conservative heat exchange Q = dt_k (T_src - T_dst) J between particle pairs."""
    for e in range(src.shape[0]):
        i, j = src[e], dst[e]
        q = dt_k * (T[i] - T[j])
        h[i] -= q / m[i]
        h[j] += q / m[j]


def test_energy_conserved_across_phase_changes_and_deletions():
    """Σ m h + booked evaporated energy stays constant with no sources (issue 5), with
    exchanges violent enough that particles cross two ranges in one step."""
    rng = np.random.default_rng(1)
    fe = load_material("iron")
    params = en.thermo_params_table([fe])
    p = params[0]
    n = 400
    h = rng.uniform(0.2, 1.3, n) * en.h_evap_end(p)   # from solid to already past evaporation
    a = _arrays(h, phase=(h > en.h_liquidus(p)).astype(np.int8))
    a["m"] = rng.uniform(1e-12, 3e-12, n)
    E0 = float(np.sum(a["m"] * a["h"]))
    E_ev = 0.0
    n_ev_total = 0
    crossed_two = 0
    for step in range(60):
        n_ev, m_ev, e_ev = _call(a, params)
        E_ev += e_ev
        n_ev_total += n_ev
        keep = ~a["evaporated"]
        a = {k: np.ascontiguousarray(v[keep]) for k, v in a.items()}
        before = np.array([en.enthalpy_range(x, p) for x in a["h"]])
        k = a["h"].size
        src = rng.integers(0, k, 4 * k).astype(np.int64)
        dst = rng.integers(0, k, 4 * k).astype(np.int64)
        _exchange(a["h"], a["m"], p, a["T"], 2e-9, src, dst)
        after = np.array([en.enthalpy_range(x, p) for x in a["h"]])
        crossed_two += int(np.sum(np.abs(after - before) >= 2))
        # heat a few particles hard so that evaporation keeps happening (energy injected is counted)
        hot = rng.integers(0, k, 3)
        dE = a["m"][hot] * 0.5 * fe.H_v
        np.add.at(a["h"], hot, 0.5 * fe.H_v)
        E0 += float(np.sum(dE))
        E_now = float(np.sum(a["m"] * a["h"])) + E_ev
        assert E_now == pytest.approx(E0, rel=1e-12)
    assert n_ev_total > 20 and crossed_two > 0


# ---------------------------------------------------------------------------------------------
# Stefan problem: melting of a half-space, Neumann two-phase solution (physics_data.md §4c)


def neumann_lambda(St_l, St_s, nu):
    """Root of St_l/(e^{λ²} erf λ) − St_s/(ν e^{ν²λ²} erfc(νλ)) = λ√π (Neumann, two-phase)."""
    g = lambda lam: (St_l / (math.exp(lam ** 2) * erf(lam))
                     - St_s / (nu * math.exp((nu * lam) ** 2) * erfc(nu * lam)) - lam * math.sqrt(math.pi))
    return brentq(g, 1e-6, 5.0, xtol=1e-14)


def test_neumann_root_matches_published_one_phase_values():
    # one-phase limit (St_s = 0): λ e^{λ²} erf λ = St/√π, table of physics_data.md §4c
    for St, lam in [(0.1, 0.22002), (0.5, 0.46479), (1.0, 0.62006), (2.0, 0.80060)]:
        assert neumann_lambda(St, 0.0, 1.0) == pytest.approx(lam, abs=2e-5)


@njit(cache=False)  # test-local helper: no cache (module name differs under pytest)
def _fv_enthalpy_melting(h, params, rho, dx, dt, n_steps, T_w, T, k, t_half):
    """Explicit 1D finite-volume enthalpy conduction: ρ dh/dt = ∂x(k ∂x T), T(0) = T_w,
    adiabatic far end, k per cell from the enthalpy (harmonic mean at faces).

    t_half[i] is set to the time (interpolated within the step) at which cell i is half
    melted: the moment the sharp front of the exact solution passes the cell centre."""
    n = h.shape[0]
    h_half = params[en.H_SOL] + 0.5 * params[en.H_F]
    for step in range(n_steps):
        for i in range(n):
            T[i] = en.temperature_from_enthalpy(h[i], params)
            k[i] = en.conductivity_from_enthalpy(h[i], params)
        q_in = k[0] * (T_w - T[0]) / (0.5 * dx)
        for i in range(n):
            q_out = 0.0
            if i + 1 < n:
                kf = 2.0 * k[i] * k[i + 1] / (k[i] + k[i + 1])
                q_out = kf * (T[i] - T[i + 1]) / dx
            h_old = h[i]
            h[i] += dt * (q_in - q_out) / (rho * dx)
            if t_half[i] < 0.0 and h[i] >= h_half:
                t_half[i] = (step + (h_half - h_old) / (h[i] - h_old)) * dt
            q_in = q_out


def _stefan_material():
    fe = load_material("iron")
    # constant properties and one density, as the Neumann solution assumes
    return dataclasses.replace(fe, k_s=30.0, k_s_T=(300.0,), k_s_values=(30.0,), k_l=40.0, dk_l_dT=0.0,
                               rho_l=fe.rho_s, drho_l_dT=0.0)


def stefan_front_error(n_cells, t_end=2e-3, L=0.6e-3, dT_wall=500.0, T_i=300.0, x_min=15e-6):
    """Melt a Fe half-space (wall T_m + dT_wall, solid at T_i) with the enthalpy model.

    Returns (mean relative error of the front, λ, front positions x_c, their times): for each
    cell centre x_c in [x_min, X(t_end)] the time the cell is half melted gives the numerical
    front X = x_c at that time, compared with X_exact = 2λ√(α_l t)."""
    mat = _stefan_material()
    p = en.thermo_params(mat)
    rho = mat.rho_s
    a_l, a_s = mat.k_l / (rho * mat.c_l), mat.k_s / (rho * mat.c_s)
    St_l = mat.c_l * dT_wall / mat.H_f
    St_s = mat.c_s * (mat.T_solidus - T_i) / mat.H_f
    lam = neumann_lambda(St_l, St_s, math.sqrt(a_l / a_s))
    dx = L / n_cells
    dt0 = 0.2 * dx ** 2 / max(a_l, a_s)
    n_steps = int(math.ceil(t_end / dt0))
    h = np.full(n_cells, mat.c_s * T_i)
    t_half = np.full(n_cells, -1.0)
    _fv_enthalpy_melting(h, p, rho, dx, t_end / n_steps, n_steps, mat.T_solidus + dT_wall,
                         np.empty(n_cells), np.empty(n_cells), t_half)
    x_c = (np.arange(n_cells) + 0.5) * dx
    sel = (t_half > 0.0) & (x_c >= x_min)
    X_exact = 2.0 * lam * np.sqrt(a_l * t_half[sel])
    err = float(np.mean(np.abs(x_c[sel] - X_exact) / X_exact))
    return err, lam, x_c[sel], t_half[sel]


@pytest.mark.validation
def test_stefan_melting_front_against_neumann_at_two_resolutions():
    e1, lam, x1, _ = stefan_front_error(100)
    e2, _, x2, _ = stefan_front_error(200)
    print(f"Stefan (Fe, T_w - T_m = 500 K, T_i = 300 K, k_s 30, k_l 40): lambda = {lam:.5f}; "
          f"front {x1[0]*1e6:.0f}-{x1[-1]*1e6:.0f} um: mean error dx = 6 um {e1:.2%} ({x1.size} cells), "
          f"dx = 3 um {e2:.2%} ({x2.size} cells)")
    assert x1.size >= 5 and x1[-1] > 40e-6
    assert e1 < 0.06 and e2 < 0.03   # first order: 4.0 % and 2.1 % measured
    assert e2 < 0.7 * e1
