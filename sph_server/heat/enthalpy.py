"""Enthalpy formulation of melting and evaporation (paper §2.1, Fig. 1).

The thermal state of a particle is its specific enthalpy ``h`` [J/kg], referenced so that
``h = c_s T`` in the solid (paper Fig. 1 and eq. 4). Temperature follows from ``h`` through
five ranges (``docs/internals.md``)::

    solid        h <  h_sol = c_s T_sol                         T = h / c_s
    melting      h_sol <= h <= h_liq = h_sol + H_f              T = T_sol + (h - h_sol)/H_f (T_liq - T_sol)
                                                                (a plateau T = T_sol when T_sol = T_liq)
    liquid       h_liq <  h <  h_ev0 = h_liq + c_l (T_v - T_liq) T = T_liq + (h - h_liq) / c_l
    evaporation  h_ev0 <= h <= h_ev1 = h_ev0 + H_v              T = T_v
    beyond       h > h_ev1: the particle has evaporated (``sph_server.heat.phase_change`` deletes it
                 and books m h); its temperature is reported as T_v.

``h_ev0`` is exactly the bracket of paper eq. 4: c_s T_m + H_f + c_l (T_e − T_l).

The formulas write the specific enthalpy ``h`` as the paper does; in code it is ``enthalpy``
(``h`` alone is the smoothing length). The particle field, checkpoint array and frame field
keep the name ``h`` (a contract).

Use from a step (numba)::

    params = thermo_params(material)               # once, (N_THERMO,) float64
    temperatures_from_enthalpy(p.h, params, T)     # T[:] = T(h[:]) after the enthalpy update
    k_i = conductivity(T[i], params)               # inside a conduction kernel
    k_i = conductivity_from_enthalpy(p.h[i], params)  # same, but resolves the melting plateau

For several materials stack rows: ``thermo_params_table([mat0, mat1])`` (n_mat, N_THERMO) and
index it by the particle's ``material`` field.

Index layout of ``params`` (module constants): ``C_S, C_L, T_SOL, T_LIQ, T_VAP, H_F, H_V`` (the
material data), ``H_SOL, H_LIQ, H_EV0, H_EV1`` (range boundaries, J/kg), ``K_L0, DK_L``
(liquid conductivity at T_liq and its slope), ``N_KS`` (points in the solid conductivity
table, stored as float), ``KS_T0 .. KS_T0+MAX_TABLE-1`` (table temperatures, K) and
``KS_K0 .. KS_K0+MAX_TABLE-1`` (table conductivities, W/(m K)).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from sph_server.base.materials import MAX_TABLE, Material

__all__ = [
    "N_THERMO", "C_S", "C_L", "T_SOL", "T_LIQ", "T_VAP", "H_F", "H_V", "H_SOL", "H_LIQ",
    "H_EV0", "H_EV1", "K_L0", "DK_L", "N_KS", "KS_T0", "KS_K0",
    "SOLID", "MELTING", "LIQUID", "EVAPORATING", "EVAPORATED",
    "thermo_params", "thermo_params_table", "h_solidus", "h_liquidus", "h_evap_start",
    "h_evap_end", "temperature_from_enthalpy", "temperatures_from_enthalpy",
    "enthalpy_from_temperature", "liquid_fraction", "conductivity",
    "conductivity_from_enthalpy", "heat_capacity", "enthalpy_range",
]

C_S, C_L, T_SOL, T_LIQ, T_VAP, H_F, H_V = 0, 1, 2, 3, 4, 5, 6
H_SOL, H_LIQ, H_EV0, H_EV1 = 7, 8, 9, 10
K_L0, DK_L, N_KS = 11, 12, 13
KS_T0 = 14
KS_K0 = KS_T0 + MAX_TABLE
N_THERMO = KS_K0 + MAX_TABLE

# enthalpy ranges returned by enthalpy_range
SOLID, MELTING, LIQUID, EVAPORATING, EVAPORATED = 0, 1, 2, 3, 4


def thermo_params(material: Material) -> np.ndarray:
    """Pack a material's thermal data for numba.

    Returns
    -------
    params : (N_THERMO,) float64
        Layout in the module docstring.
    """
    m = material
    p = np.zeros(N_THERMO, dtype=np.float64)
    p[C_S], p[C_L] = m.c_s, m.c_l
    p[T_SOL], p[T_LIQ], p[T_VAP] = m.T_solidus, m.T_liquidus, m.T_vap
    p[H_F], p[H_V] = m.H_f, m.H_v
    p[H_SOL] = m.c_s * m.T_solidus
    p[H_LIQ] = p[H_SOL] + m.H_f
    p[H_EV0] = p[H_LIQ] + m.c_l * (m.T_vap - m.T_liquidus)
    p[H_EV1] = p[H_EV0] + m.H_v
    p[K_L0], p[DK_L] = m.k_l, m.dk_l_dT
    n = len(m.k_s_T)
    if not 1 <= n <= MAX_TABLE:
        raise ValueError(f"material '{m.name}': k_s table has {n} points, 1..{MAX_TABLE} allowed")
    p[N_KS] = n
    p[KS_T0:KS_T0 + n] = m.k_s_T
    p[KS_K0:KS_K0 + n] = m.k_s_values
    return p


def thermo_params_table(materials) -> np.ndarray:
    """Stack :func:`thermo_params` rows: (n_mat, N_THERMO) float64, row = material index."""
    return np.ascontiguousarray(np.stack([thermo_params(m) for m in materials]))


@njit(cache=True)
def h_solidus(params):
    """Start of melting / end of solidification, h_sol = c_s T_sol [J/kg]."""
    return params[H_SOL]


@njit(cache=True)
def h_liquidus(params):
    """End of melting, h_liq = c_s T_sol + H_f [J/kg]."""
    return params[H_LIQ]


@njit(cache=True)
def h_evap_start(params):
    """Start of evaporation, h_ev0 = c_s T_sol + H_f + c_l (T_v − T_liq) [J/kg] (eq. 4's bracket)."""
    return params[H_EV0]


@njit(cache=True)
def h_evap_end(params):
    """End of evaporation, h_ev1 = h_ev0 + H_v [J/kg]; beyond it a particle is deleted."""
    return params[H_EV1]


@njit(cache=True)
def enthalpy_range(enthalpy, params):
    """Range of Fig. 1 that h [J/kg] lies in: SOLID, MELTING, LIQUID, EVAPORATING, EVAPORATED.

    Boundaries belong to the latent ranges: h = h_sol and h = h_liq are MELTING, h = h_ev0
    and h = h_ev1 are EVAPORATING.
    """
    if enthalpy < params[H_SOL]:
        return SOLID
    if enthalpy <= params[H_LIQ]:
        return MELTING
    if enthalpy < params[H_EV0]:
        return LIQUID
    if enthalpy <= params[H_EV1]:
        return EVAPORATING
    return EVAPORATED


@njit(cache=True)
def temperature_from_enthalpy(enthalpy, params):
    """Temperature T [K] of specific enthalpy h [J/kg] (paper Fig. 1; formulas in the module docstring).

    Continuous and non-decreasing in h. Negative h gives negative T = h/c_s (an upstream bug
    shows as such, it is not hidden); h beyond the end of evaporation gives T_v.
    """
    if enthalpy < params[H_SOL]:
        return enthalpy / params[C_S]
    if enthalpy <= params[H_LIQ]:
        return (params[T_SOL]
                + (enthalpy - params[H_SOL]) / params[H_F] * (params[T_LIQ] - params[T_SOL]))
    if enthalpy < params[H_EV0]:
        return params[T_LIQ] + (enthalpy - params[H_LIQ]) / params[C_L]
    return params[T_VAP]


@njit(cache=True)
def temperatures_from_enthalpy(enthalpy, params, out):
    """Array form of :func:`temperature_from_enthalpy`.

    Parameters
    ----------
    enthalpy : (n,) float64, J/kg
    params : (N_THERMO,) float64
    out : (n,) float64, K — written.
    """
    for i in range(enthalpy.shape[0]):
        out[i] = temperature_from_enthalpy(enthalpy[i], params)


@njit(cache=True)
def enthalpy_from_temperature(T, params):
    """Specific enthalpy h [J/kg] at temperature T [K]; inverse of :func:`temperature_from_enthalpy`.

    Where T does not fix h (on a plateau: T = T_sol = T_liq, or T = T_v) it returns the
    plateau's start (h_sol, h_ev0); T > T_v gives h_ev0 as well (no vapour states).
    """
    T_sol, T_liq = params[T_SOL], params[T_LIQ]
    if T < T_sol:
        return params[C_S] * T
    if T < T_liq:  # only reached with a mushy range T_sol < T_liq
        return params[H_SOL] + (T - T_sol) / (T_liq - T_sol) * params[H_F]
    if T == T_liq and T_liq == T_sol:
        return params[H_SOL]
    if T < params[T_VAP]:
        return params[H_LIQ] + params[C_L] * (T - T_liq)
    return params[H_EV0]


@njit(cache=True)
def liquid_fraction(enthalpy, params):
    """Liquid mass fraction in [0, 1]: (h − h_sol)/H_f clipped (1 from h_liq on)."""
    f = (enthalpy - params[H_SOL]) / params[H_F]
    if f < 0.0:
        return 0.0
    if f > 1.0:
        return 1.0
    return f


@njit(cache=True)
def _k_solid(T, params):
    n = int(params[N_KS])
    if T <= params[KS_T0]:
        return params[KS_K0]
    for i in range(1, n):
        T1 = params[KS_T0 + i]
        if T <= T1:
            T0 = params[KS_T0 + i - 1]
            k0 = params[KS_K0 + i - 1]
            return k0 + (T - T0) / (T1 - T0) * (params[KS_K0 + i] - k0)
    return params[KS_K0 + n - 1]


@njit(cache=True)
def _k_liquid(T, params):
    return params[K_L0] + params[DK_L] * (T - params[T_LIQ])


@njit(cache=True)
def conductivity(T, params):
    """Thermal conductivity k [W/(m K)] at T [K].

    Solid (T < T_sol): the material's k_s table, linear in between, clamped outside.
    Liquid (T >= T_liq): k_l + dk_l/dT (T − T_liq), evaluated at most at T_v.
    Mushy range (T_sol <= T < T_liq): linear between k_s(T_sol) and k_l(T_liq).
    On a plateau (T_sol = T_liq) T cannot tell solid from liquid; T = T_sol then gives the
    liquid value — use :func:`conductivity_from_enthalpy` to blend by liquid fraction.
    """
    T_sol, T_liq = params[T_SOL], params[T_LIQ]
    if T < T_sol:
        return _k_solid(T, params)
    if T < T_liq:
        w = (T - T_sol) / (T_liq - T_sol)
        return (1.0 - w) * _k_solid(T_sol, params) + w * _k_liquid(T_liq, params)
    return _k_liquid(min(T, params[T_VAP]), params)


@njit(cache=True)
def conductivity_from_enthalpy(enthalpy, params):
    """k [W/(m K)] at enthalpy h [J/kg]: in the melting range the mass-fraction blend
    (1 − f) k_s(T_sol) + f k_l(T_liq) with f = :func:`liquid_fraction`; elsewhere
    :func:`conductivity` at T(h). Resolves a melting plateau."""
    if enthalpy < params[H_SOL] or enthalpy > params[H_LIQ]:
        return conductivity(temperature_from_enthalpy(enthalpy, params), params)
    f = liquid_fraction(enthalpy, params)
    return (1.0 - f) * _k_solid(params[T_SOL], params) + f * _k_liquid(params[T_LIQ], params)


@njit(cache=True)
def heat_capacity(T, params):
    """Sensible heat capacity c [J/(kg K)] at T [K]: c_s below T_sol, c_l from T_liq on,
    linear between in a mushy range.

    The latent heats are not in c: they live in the enthalpy ranges. Use c for the diffusion
    time-step limit Δt <= ζ ρ c h²/k and for diffusivities, not to convert dh into dT.
    """
    T_sol, T_liq = params[T_SOL], params[T_LIQ]
    if T < T_sol:
        return params[C_S]
    if T < T_liq:
        w = (T - T_sol) / (T_liq - T_sol)
        return (1.0 - w) * params[C_S] + w * params[C_L]
    return params[C_L]
