"""Heat conduction on specific enthalpy (Cleary & Monaghan 1999).

The energy equation is written for the specific enthalpy ``h`` (J/kg), the thermal
state of every particle (``docs/internals.md``):

    dh_i/dt = sum_j  m_j / (rho_i rho_j) * 4 k_i k_j / (k_i + k_j)
                     * (T_i - T_j) * (x_ij . grad_i W_ij) / (r_ij^2 + eta^2)

[CM99] P.W. Cleary, J.J. Monaghan, J. Comput. Phys. 148 (1999) 227, eq. (4.5)
(Brookshaw's second derivative with the harmonic mean of the conductivities, which
keeps the flux continuous across a jump in k).  ``eta^2 = HEAT_ETA2 h^2``.  The temperature
T(h) and the conductivity k(T) come from ``sph_server.enthalpy`` (one function each),
so temperature-dependent k and c and latent heat enter only through them.

Thermal boundary codes (particle field ``heat_bc``): 0 free, 1 fixed temperature
(takes part as a source, its h never changes), 2 adiabatic (takes no part).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from sph_server.kernels import kernel_dw_over_r
from sph_server.particles import HEAT_ADIABATIC, HEAT_FIXED, HEAT_FREE  # noqa: F401

#: eta^2 / h^2 in the conduction term.  It only guards r -> 0 (particles never coincide
#: on a lattice); the 0.01 customary for artificial viscosity would bias the nearest
#: neighbours' flux by eta^2/dx^2 = 1.7 % at h = 1.3 dx, an error that does not fall
#: with resolution (measured: the Gaussian-pulse error then stalls at 0.12 %).
HEAT_ETA2 = 1e-4

try:  # the enthalpy-temperature relation belongs to the phase-change work
    from sph_server.enthalpy import conductivity as _conductivity
    from sph_server.enthalpy import heat_capacity as _heat_capacity
    from sph_server.enthalpy import temperature_from_enthalpy as _temperature_from_enthalpy

    HAVE_ENTHALPY = True
except ImportError:  # pragma: no cover - only before sph_server.enthalpy exists
    HAVE_ENTHALPY = False


@njit(cache=True)
def heat_pair(m_j, rho_i, rho_j, k_i, k_j, T_i, T_j, F, r2, eta2):
    """One pair's contribution to dh_i/dt, W/kg ([CM99] eq. 4.5; see module docstring).

    ``F = (1/r) dW/dr`` so ``x_ij . grad_i W_ij = F r2``.
    """
    ksum = k_i + k_j
    if ksum <= 0.0:
        return 0.0
    return m_j / (rho_i * rho_j) * (4.0 * k_i * k_j / ksum) * (T_i - T_j) * F * r2 / (r2 + eta2)


@njit(cache=True, parallel=True)
def heat_rates(x, m, rho, T, k, heat_bc, nbr_start, nbr_idx, h, kernel, sigma, out_dh):
    """dh/dt by conduction for every free particle ([CM99] eq. 4.5).

    Parameters
    ----------
    x : (n, dim) float64, m;  m : (n,) float64, kg;  rho : (n,) float64, kg/m^3.
    T : (n,) float64, K;  k : (n,) float64, W/(m K);  heat_bc : (n,) int8.
    nbr_start : (n+1,) int64;  nbr_idx : (nnz,) int32.
    h : float, m;  kernel : int;  sigma : float — kernel normalisation.
    out_dh : (n,) float64, W/kg — zero for fixed and adiabatic particles.
    """
    n, dim = x.shape
    eta2 = HEAT_ETA2 * h * h
    r2max = 4.0 * h * h
    for i in prange(n):
        out_dh[i] = 0.0
        if heat_bc[i] != HEAT_FREE:
            continue
        acc = 0.0
        for kk in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[kk]
            if heat_bc[j] == HEAT_ADIABATIC:
                continue
            r2 = 0.0
            for d in range(dim):
                dd = x[i, d] - x[j, d]
                r2 += dd * dd
            if r2 >= r2max:
                continue
            F = kernel_dw_over_r(r2 ** 0.5, h, sigma, kernel)
            acc += heat_pair(m[j], rho[i], rho[j], k[i], k[j], T[i], T[j], F, r2, eta2)
        out_dh[i] = acc


if HAVE_ENTHALPY:

    @njit(cache=True, parallel=True)
    def thermal_fields(h, material, params_table, out_T, out_k, out_c):
        """T(h), k(T), c(T) of every particle through ``sph_server.enthalpy``.

        h : (n,) float64 J/kg;  material : (n,) int8 index into params_table;
        params_table : (n_materials, N_THERMO) float64 (rows from ``thermo_params``);
        out_T : (n,) K;  out_k : (n,) W/(m K);  out_c : (n,) J/(kg K).
        """
        for i in prange(h.shape[0]):
            prm = params_table[material[i]]
            Ti = _temperature_from_enthalpy(h[i], prm)
            out_T[i] = Ti
            out_k[i] = _conductivity(Ti, prm)
            out_c[i] = _heat_capacity(Ti, prm)

else:  # pragma: no cover

    def thermal_fields(h, material, params_table, out_T, out_k, out_c):
        raise ImportError(
            "heat conduction needs sph_server.enthalpy (temperature_from_enthalpy, "
            "conductivity, heat_capacity), which is not installed yet"
        )


def diffusion_dt(h, rho, k, c, heat_bc, zeta):
    """Explicit diffusion limit dt <= zeta h^2 / alpha_max, alpha = k/(rho c) (s).

    [CM99] sect. 5 use zeta ~ 0.1-0.15.  Only free particles count.  Returns inf if none.
    """
    free = heat_bc == HEAT_FREE
    if not np.any(free):
        return np.inf
    alpha = k[free] / (rho[free] * c[free])
    amax = float(np.max(alpha))
    if not amax > 0.0:
        return np.inf
    return zeta * h * h / amax
