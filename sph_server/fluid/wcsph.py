"""Weakly compressible SPH for the melt (Monaghan 1994, 2012): one fused pair loop.

Vocabulary (PySPH): destination ``i``, source ``j``, ``x_ij = x_i - x_j``, ``r = |x_ij|``,
``grad_i W_ij = F_ij x_ij`` with ``F_ij = (1/r) dW/dr`` (:func:`kernel_dw_over_r`),
``eta^2 = 0.01 h^2``.  Every loop is parallel over the destination ``i`` and writes only
row ``i`` (no scatter), so results are deterministic.

Terms (each on a mobile destination i, i.e. a liquid particle of kind 0):

* Continuity [Monaghan12, eq. (3.1)] in the form of [Adami12, eq. (6)] that also holds
  with boundary particles of another density:
  ``drho_i/dt = rho_i sum_j V_j (v_i - v_j) . grad_i W_ij``, ``V_j = m_j / rho_j``.
* delta-SPH density diffusion [Molteni09, eq. (12)] (fluid sources only), with the
  hydrostatic part of the density difference removed [Fourtakas19, eq. (13)] so that a
  resting column keeps its density gradient:
  ``+ delta h c0 sum_j 2 (rho_j - rho_i - rho^H_ji) (x_ji . grad_i W_ij)/(r^2 + eta^2) V_j``,
  ``rho^H_ji = rho0 ((1 + rho0 g . x_ji / B)^(1/gamma) - 1)``.
* Pressure [Monaghan12, eq. (3.6)]:
  ``a_i = - sum_j m_j (p_i/rho_i^2 + p_j/rho_j^2 + Pi_ij) grad_i W_ij``.
* Artificial viscosity [Monaghan92, eq. (4.1)]: for ``v_ij . x_ij < 0``,
  ``Pi_ij = - alpha c0 mu_ij / rho_bar``, ``mu_ij = h v_ij . x_ij /(r^2 + eta^2)``.
* Laminar viscosity [Morris97, eq. (8)]:
  ``a_i += sum_j m_j (mu_i + mu_j) (x_ij . grad_i W_ij) / (rho_i rho_j (r^2+eta^2)) v_ij``
  with ``mu = rho nu``.
* Gravity: ``a_i += g``, ``g = -g e_{dim-1}``.
* Tait equation of state [Monaghan94; Batchelor]:
  ``p = B ((rho/rho0)^gamma - 1) + p_bg``, ``B = rho0 c0^2 / gamma``.

Boundary particles (walls and solid particles, ``mobile == 0``) enter as sources with
the pressure, density and velocity that ``sph_server.fluid.boundary`` extrapolates to them
[Adami12]: ``p_j``, ``rho_eff_j`` and, in the viscous terms only, ``v_visc_j``.

When ``do_heat`` is true the same loop also evaluates Cleary & Monaghan heat conduction
(:func:`sph_server.heat.heat_conduction.heat_pair`), so position data is read once per pair, with
the free-surface mirror terms of ``sph_server.heat.heat_conduction`` when ``plane_d`` is given
(``[solver] conduction = "corrected"``); :func:`sph_server.heat.heat_conduction.heat_rates` is the
same sum on its own.

References
----------
[Monaghan92] J.J. Monaghan, Annu. Rev. Astron. Astrophys. 30 (1992) 543.
[Monaghan94] J.J. Monaghan, J. Comput. Phys. 110 (1994) 399.
[Monaghan12] J.J. Monaghan, Annu. Rev. Fluid Mech. 44 (2012) 323.
[Morris97] J.P. Morris, P.J. Fox, Y. Zhu, J. Comput. Phys. 136 (1997) 214.
[Molteni09] D. Molteni, A. Colagrossi, Comput. Phys. Commun. 180 (2009) 861.
[Fourtakas19] G. Fourtakas et al., Comput. Fluids 190 (2019) 346.
[Adami12] S. Adami, X.Y. Hu, N.A. Adams, J. Comput. Phys. 231 (2012) 7057.
"""

from __future__ import annotations

from numba import njit, prange

from sph_server.heat.heat_conduction import (HEAT_ADIABATIC, HEAT_ETA2, HEAT_FREE, heat_pair,
                                        listed_row_dh, mirror_pair)
from sph_server.base.kernels import kernel_dw_over_r, support_radius2


@njit(cache=True)
def tait_pressure(rho, rho0, B, gamma, p_bg):
    """Tait EOS p = B((rho/rho0)^gamma - 1) + p_bg, Pa (scalar; rho kg/m^3, B Pa)."""
    return B * ((rho / rho0) ** gamma - 1.0) + p_bg


@njit(cache=True)
def tait_density(p, rho0, B, gamma, p_bg):
    """Inverse Tait EOS: rho = rho0 (1 + (p - p_bg)/B)^(1/gamma), kg/m^3.

    The base is floored at 1e-3 so that a strongly negative extrapolated wall pressure
    cannot produce a zero or complex density.
    """
    base = 1.0 + (p - p_bg) / B
    if base < 1e-3:
        base = 1e-3
    return rho0 * base ** (1.0 / gamma)


@njit(cache=True, parallel=True)
def tait_pressures(rho, mobile, rho0, B, gamma, p_bg, out_p):
    """Tait pressure of every mobile particle (others untouched).

    rho : (n,) float64 kg/m^3; mobile : (n,) int8; out_p : (n,) float64 Pa.
    """
    for i in prange(rho.shape[0]):
        if mobile[i]:
            out_p[i] = tait_pressure(rho[i], rho0, B, gamma, p_bg)


@njit(cache=True, parallel=True)
def fluid_rates(x, v, m, rho, rho_eff, p, v_visc, mobile, nbr_start, nbr_idx,
                h, kernel, w_norm, c0, alpha, nu, delta, gravity, rho0, B, gamma,
                do_heat, T, k, heat_bc, plane_n, plane_d, norm_c,
                pair_use, pair_start, pair_j, pair_F, pair_r2, pair_m, mirror_f, mirror_F,
                mirror_r2, out_a, out_drho, out_dh):
    """Continuity, momentum (pressure + artificial + laminar viscosity + gravity) and,
    if ``do_heat``, heat conduction, in one pair loop (formulas in the module docstring).

    Parameters
    ----------
    x : (n, dim) float64, m;  v : (n, dim) float64, m/s — actual velocity.
    m : (n,) float64, kg;  rho : (n,) float64, kg/m^3 — the particles' own density.
    rho_eff : (n,) float64, kg/m^3 — rho for mobile particles, the Adami density for
        boundary particles (used in V_j and the momentum terms).
    p : (n,) float64, Pa — Tait pressure (mobile) or extrapolated pressure (boundary).
    v_visc : (n, dim) float64, m/s — velocity used in the viscous terms.
    mobile : (n,) int8 — 1 for liquid particles that move.
    nbr_start : (n+1,) int64;  nbr_idx : (nnz,) int32 — CSR neighbour list.
    h : float, m;  kernel : int;  w_norm : float — kernel normalisation.
    c0 : float, m/s;  alpha : float (-);  nu : float, m^2/s;  delta : float (-).
    gravity : (dim,) float64, m/s^2;  rho0 : kg/m^3;  B : Pa;  gamma : - (Tait).
    do_heat : bool;  T : (n,) K (fixed particles: the temperature they show, see
        ``sph_server.fluid.boundary.wall_temperatures``);  k : (n,) W/(m K);  heat_bc : (n,) int8.
    plane_n : (n, dim) float64;  plane_d : (n,) float64, m — surface planes
        (:func:`sph_server.heat.heat_conduction.surface_planes`); length 0: no mirror terms.
    norm_c : (n,) float64 — :func:`sph_server.heat.heat_conduction.laplacian_normalisation`;
        length 0: none.
    pair_use : (n,) int8 or empty — rows whose conduction pairs are taken from
        ``pair_start ... mirror_r2`` (:func:`sph_server.heat.conduction_cache.rigid_pairs`:
        a non-mobile free row whose neighbours have not moved since they were listed)
        instead of the neighbour list: the same terms in the same order, without the
        distances, kernels and mirror planes of the pairs.
    out_a : (n, dim) float64, m/s^2 — written for mobile i, zero elsewhere.
    out_drho : (n,) float64, kg/(m^3 s) — written for mobile i, zero elsewhere.
    out_dh : (n,) float64, W/kg — written if do_heat (zero for non-free particles).
    """
    n, dim = x.shape
    eta2 = 0.01 * h * h
    eta2_heat = HEAT_ETA2 * h * h
    r2max = support_radius2(h)
    mirror = do_heat and plane_d.shape[0] > 0
    normalise = do_heat and norm_c.shape[0] > 0
    cached = do_heat and pair_use.shape[0] > 0
    for i in prange(n):
        mob = mobile[i]
        heat_i = do_heat and heat_bc[i] == HEAT_FREE
        for d in range(dim):
            out_a[i, d] = 0.0
        out_drho[i] = 0.0
        if do_heat:
            out_dh[i] = 0.0
        if not mob and not heat_i:
            continue
        surf_i = heat_i and mirror and plane_d[i] > 0.0
        c_i = norm_c[i] if heat_i and normalise else 1.0
        rho_i = rho[i]
        if cached and heat_i and not mob and pair_use[i] != 0:
            # a rigid row's conduction from its listed pairs (the terms of the loop below)
            out_dh[i] = listed_row_dh(i, m, rho, k, T, heat_bc, normalise, c_i, norm_c,
                                      pair_start, pair_j, pair_F, pair_r2, pair_m, mirror_f,
                                      mirror_F, mirror_r2, eta2_heat)
            continue
        pi_r2 = p[i] / (rho_i * rho_i)
        mu_i = rho_i * nu
        drho = 0.0
        dh = 0.0
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for kk in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[kk]
            xij0 = x[i, 0] - x[j, 0]
            xij1 = x[i, 1] - x[j, 1]
            xij2 = x[i, 2] - x[j, 2] if dim == 3 else 0.0
            r2 = xij0 * xij0 + xij1 * xij1 + xij2 * xij2
            if r2 >= r2max:
                continue
            r = r2 ** 0.5
            F = kernel_dw_over_r(r, h, w_norm, kernel)
            if heat_i and heat_bc[j] != HEAT_ADIABATIC:
                qh = heat_pair(m[j], rho_i, rho[j], k[i], k[j], T[i], T[j], F, r2, eta2_heat)
                if heat_bc[j] == HEAT_FREE:
                    if surf_i or (mirror and plane_d[j] > 0.0):
                        rm2, f = mirror_pair(x, m, rho, i, j, plane_n, plane_d, r2, dim)
                        if 0.0 < rm2 < r2max:
                            Fm = kernel_dw_over_r(rm2 ** 0.5, h, w_norm, kernel)
                            qh += f * heat_pair(m[j], rho_i, rho[j], k[i], k[j], T[i], T[j],
                                                Fm, rm2, eta2_heat)
                    if normalise:
                        qh *= 0.5 * (c_i + norm_c[j])   # as heat_conduction.heat_rates
                elif normalise:
                    qh *= c_i
                dh += qh
            if not mob:
                continue
            rho_j = rho_eff[j]
            Vj = m[j] / rho_j
            # continuity (Adami12 eq. 6)
            vij0 = v[i, 0] - v[j, 0]
            vij1 = v[i, 1] - v[j, 1]
            vij2 = v[i, 2] - v[j, 2] if dim == 3 else 0.0
            drho += rho_i * Vj * F * (vij0 * xij0 + vij1 * xij1 + vij2 * xij2)
            if delta > 0.0 and mobile[j]:
                # hydrostatic part of rho_j - rho_i, removed [Fourtakas19, eq. (13)]
                gx = gravity[0] * xij0 + gravity[1] * xij1
                if dim == 3:
                    gx += gravity[2] * xij2
                rho_h = rho0 * ((1.0 - rho0 * gx / B) ** (1.0 / gamma) - 1.0)
                # x_ji . grad_i W = -F r^2
                drho += (delta * h * c0 * 2.0 * (rho_j - rho_i - rho_h) * (-F * r2)
                         / (r2 + eta2) * Vj)
            # viscous relative velocity (ghost velocity for boundary sources)
            wij0 = v[i, 0] - v_visc[j, 0]
            wij1 = v[i, 1] - v_visc[j, 1]
            wij2 = v[i, 2] - v_visc[j, 2] if dim == 3 else 0.0
            coef = pi_r2 + p[j] / (rho_j * rho_j)
            if alpha > 0.0:
                vdotx = wij0 * xij0 + wij1 * xij1 + wij2 * xij2
                if vdotx < 0.0:
                    mu_ij = h * vdotx / (r2 + eta2)
                    coef += -alpha * c0 * mu_ij / (0.5 * (rho_i + rho_j))
            s = -m[j] * coef * F
            a0 += s * xij0
            a1 += s * xij1
            a2 += s * xij2
            if nu > 0.0:
                lam = m[j] * (mu_i + rho_j * nu) * F * r2 / (rho_i * rho_j * (r2 + eta2))
                a0 += lam * wij0
                a1 += lam * wij1
                a2 += lam * wij2
        if heat_i:
            out_dh[i] = dh
        if mob:
            out_drho[i] = drho
            out_a[i, 0] = a0 + gravity[0]
            out_a[i, 1] = a1 + gravity[1]
            if dim == 3:
                out_a[i, 2] = a2 + gravity[2]
