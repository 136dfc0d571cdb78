"""Heat conduction on specific enthalpy (Cleary & Monaghan 1999).

The energy equation is written for the specific enthalpy ``h`` (J/kg), the thermal
state of every particle (``docs/internals.md``):

    dh_i/dt = sum_j  m_j / (rho_i rho_j) * 4 k_i k_j / (k_i + k_j)
                     * (T_i - T_j) * (x_ij . grad_i W_ij) / (r_ij^2 + eta^2)

[CM99] P.W. Cleary, J.J. Monaghan, J. Comput. Phys. 148 (1999) 227, eq. (4.5)
(Brookshaw's second derivative with the harmonic mean of the conductivities, which
keeps the flux continuous across a jump in k).  ``eta^2 = HEAT_ETA2 h^2``.  The temperature
T(h) and the conductivity k(T) come from ``sph_server.heat.enthalpy`` (one function each),
so temperature-dependent k and c and latent heat enter only through them.

Thermal boundary codes (particle field ``heat_bc``): 0 free, 1 fixed temperature
(takes part as a source, its h never changes), 2 adiabatic (takes no part).

Boundary-consistent conduction (``[solver] conduction = "corrected"``, the default)
------------------------------------------------------------------------------------
The sum above, truncated at a free (insulated) surface, conducts too little there: lattice
sums at h = 1.3 dx give the top layer 0.77 of the bulk conductance along the surface (bulk
0.979) and 0.90 across the first layer.  A renormalised kernel gradient
(``L_i = (sum_j V_j x_ji (x) grad_i W_ij)^-1``, Bonet & Lok 1999; used as
``e_ij . (L_i + L_j)/2 . e_ij`` to stay antisymmetric) fixes the tangential part but not the
normal one: the same lattice sums give 1.35 and 0.73 for a Neumann-consistent quadratic in
the first two layers, because the one-sided first-order term already carries the normal
flux.  What an insulated surface needs is its mirror image [RL96]: every missing neighbour
is the reflection, across the surface, of a real one with the same temperature.  Folded
into the pair sum, the ghost of j seen from i is one more pair term at the mirrored distance

    r_m^2 = r_ij^2 + 4 a_i a_j,   a = distance of the particle below the pair's surface plane,

    dh_i/dt += m_j / (rho_i rho_j) * 4 k_i k_j/(k_i + k_j) * (T_i - T_j) * F(r_m) r_m^2/(r_m^2 + eta^2)

(the reflection is an isometry, so ``x_i,j' . grad W(r_m) = F(r_m) r_m^2``), times the flux
weight

    f_ij = (a_i + a_j) / max(|a_i - a_j|, s_ij),   s_ij = mean particle spacing V^(1/dim).

It is symmetric in i and j, so the flux stays pairwise antisymmetric and
``sum_i m_i dh_i/dt = 0`` to round-off.  With f = 1 (the plain image) a flat lattice surface
is exactly the reflected bulk, right for a field that is even about the surface, but a
surface that takes in heat has a normal gradient there: its even image has a kink and the
image pair between the top two layers carries (a_j - a_i)/(a_i + a_j) = 1/2 of the flux of
the pair it stands for, so the first layer keeps a contact resistance (measured: the surface
temperature under a beam converged at order 1.4).  f restores that flux for a field linear
in depth (every layer below the top one in balance, tests/sph/test_heat_conduction.py) and is
1 between particles of one layer, so the Laplacian along the surface stays the bulk's (to
0.4 % in the top two layers at h = 1.3 dx; the plain sum gives the top layer 0.77 of it).
:func:`surface_planes` says how the plane is estimated.  A
particle whose support is full has no plane, or one so far out (``a >= 2h``) that every
``r_m >= 2h``: in the bulk these terms vanish.

Each pair is then weighted by ``(c_i + c_j)/2`` (symmetric again), with the scalar
normalisation of the corrective SPH Laplacian [CBC99]

    c_i = dim / ( sum_j V_j x_ij . grad_i W_ij  + the same over i's mirror pairs ),

so that the sum takes the isotropic part of the Laplacian of a quadratic exactly on the
particles as they lie (:func:`laplacian_normalisation`).  It is what changes the bulk: on a
lattice at h = 1.3 dx (Wendland C2) the denominator is 0.979 dim, so the corrected sum
conducts 1/0.979 = 1.0215 times the [CM99] one there — the 2.1 % lattice bias of [CM99] that
no refinement at fixed h/dx removes (at h = 2 dx c = 1.000).  ``conduction = "mirror"``
keeps the mirror terms and the wall temperatures without c: in a full-support interior
that is the [CM99] sum bit for bit.

What the corrected sum does not remove is the kernel sum's own truncation in the bulk,
``L T = grad^2 T + C dx^2 grad^4 T + ...`` with ``C = 0.111`` at h = 1.3 dx (isotropic, mixed
derivatives included; a 7-point finite-volume stencil has ``dx^2/12 sum_a d^4 T/dx_a^4``).
The top two layers have the bulk's C (``tests/physics/test_conduction_boundaries.py::
test_surface_layers_conduct_like_the_bulk``); under a Gaussian beam of w = 5 dx it is what
makes the surface 2.3 % too hot (docs/work_precision.md, *Why the coarsest beam errs*).

[RL96] P.W. Randles, L.D. Libersky, Comput. Methods Appl. Mech. Engrg. 139 (1996) 375
(ghost particles mirrored across the boundary).
[BL99] J. Bonet, T.-S.L. Lok, Comput. Methods Appl. Mech. Engrg. 180 (1999) 97.
[CBC99] J.K. Chen, J.E. Beraun, T.C. Carney, Int. J. Numer. Meth. Engng. 46 (1999) 231
(corrective smoothed particle method for heat conduction: the second-derivative sum
divided by its own second moment).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from sph_server.heat.enthalpy import conductivity, heat_capacity, temperature_from_enthalpy
from sph_server.base.kernels import kernel_dw_over_r, support_radius2
from sph_server.base.particles import HEAT_ADIABATIC, HEAT_FREE

#: eta^2 / h^2 in the conduction term.  It only guards r -> 0 (particles never coincide
#: on a lattice); the 0.01 customary for artificial viscosity would bias the nearest
#: neighbours' flux by eta^2/dx^2 = 1.7 % at h = 1.3 dx, an error that does not fall
#: with resolution (measured: the Gaussian-pulse error then stalls at 0.12 %).
HEAT_ETA2 = 1e-4

#: ``rows`` of the row-selective kernels: every row
_ALL_ROWS = np.zeros(0, dtype=np.int8)

@njit(cache=True)
def heat_pair(m_j, rho_i, rho_j, k_i, k_j, T_i, T_j, F, r2, eta2):
    """One pair's contribution to dh_i/dt, W/kg ([CM99] eq. 4.5; see module docstring).

    ``F = (1/r) dW/dr`` so ``x_ij . grad_i W_ij = F r2``.
    """
    ksum = k_i + k_j
    if ksum <= 0.0:
        return 0.0
    return m_j / (rho_i * rho_j) * (4.0 * k_i * k_j / ksum) * (T_i - T_j) * F * r2 / (r2 + eta2)


#: a free particle whose normalised kernel-gradient sum |sum_j V_j grad_i W_ij| h is
#: below this has a full support (no surface plane).  Lattice values at h = 1.3 dx: 0.59-0.60
#: in the top layer, 0.035-0.07 in the second (whose mirror pairs reach only the top layer,
#: whose plane they use), up to 0.15 in a bulk lattice shaken by +-0.1 dx.  A spurious plane
#: is harmless: its a >= 2h puts every mirror beyond the support.
PLANE_GRAD_MIN = 0.2



@njit(cache=True)
def listed_row_dh(i, m, rho, k, T, heat_bc, normalise, c_i, norm_c, pair_start, pair_j, pair_F,
                  pair_r2, pair_m, mirror_f, mirror_F, mirror_r2, eta2):
    """dh_i/dt by conduction from row i's listed pairs (``conduction_cache.rigid_pairs``):
    Σ_j heat_pair(F_ij, r²_ij) (+ f_q heat_pair(F_q, r²_q) for the mirror image q of a free
    pair), each pair × ½ (c_i + c_j) with the Laplacian normalisation ``norm_c`` on (× c_i
    for a pair with a wall or adiabatic particle) — the terms of the neighbour loop of
    ``fluid_rates`` in the same order, so the same bits."""
    rho_i = rho[i]
    dh = 0.0
    for kk in range(pair_start[i], pair_start[i + 1]):
        j = pair_j[kk]
        qh = heat_pair(m[j], rho_i, rho[j], k[i], k[j], T[i], T[j], pair_F[kk], pair_r2[kk],
                       eta2)
        if heat_bc[j] == HEAT_FREE:
            q = pair_m[kk]
            if q >= 0:
                qh += mirror_f[q] * heat_pair(m[j], rho_i, rho[j], k[i], k[j], T[i], T[j],
                                              mirror_F[q], mirror_r2[q], eta2)
            if normalise:
                qh *= 0.5 * (c_i + norm_c[j])
        elif normalise:
            qh *= c_i
        dh += qh
    return dh

@njit(cache=True)
def mirror_depths(x, i, j, plane_n, plane_d, dim):
    """Depths ``(a_i, a_j)`` (m) of i and j below the pair's surface plane, ``(-1, -1)``
    when the pair has no plane (neither particle is at a surface) or one of them lies on or
    above it.  The squared distance from i to the mirror image of j is then
    ``r_ij^2 + 4 a_i a_j``.

    The plane of a surface particle p is ``{y : (y - x_p - d_p n_p) . n_p = 0}``; a pair
    uses the plane of the one of them that has one, or, when both do, the plane through the
    mean of their plane points with the normal ``(n_i + n_j)/|n_i + n_j|`` — symmetric in
    i and j.  ``a = (q - x) . n``.
    """
    di = plane_d[i]
    dj = plane_d[j]
    if di <= 0.0 and dj <= 0.0:
        return -1.0, -1.0
    n0 = 0.0
    n1 = 0.0
    n2 = 0.0
    if di > 0.0 and dj > 0.0:
        n0 = plane_n[i, 0] + plane_n[j, 0]
        n1 = plane_n[i, 1] + plane_n[j, 1]
        if dim == 3:
            n2 = plane_n[i, 2] + plane_n[j, 2]
        nn = (n0 * n0 + n1 * n1 + n2 * n2) ** 0.5
        if nn < 1e-6:  # opposite faces of a sheet: no common plane
            return -1.0, -1.0
        n0 /= nn
        n1 /= nn
        n2 /= nn
        # q = ((x_i + d_i n_i) + (x_j + d_j n_j)) / 2;  a_i = (q - x_i) . n
        q0 = 0.5 * (x[i, 0] + di * plane_n[i, 0] + x[j, 0] + dj * plane_n[j, 0])
        q1 = 0.5 * (x[i, 1] + di * plane_n[i, 1] + x[j, 1] + dj * plane_n[j, 1])
        q2 = 0.0
        if dim == 3:
            q2 = 0.5 * (x[i, 2] + di * plane_n[i, 2] + x[j, 2] + dj * plane_n[j, 2])
    else:  # the one with a plane
        p = np.int64(i) if di > 0.0 else np.int64(j)
        dp = plane_d[p]
        n0 = plane_n[p, 0]
        n1 = plane_n[p, 1]
        q0 = x[p, 0] + dp * n0
        q1 = x[p, 1] + dp * n1
        q2 = 0.0
        if dim == 3:
            n2 = plane_n[p, 2]
            q2 = x[p, 2] + dp * n2
    ai = (q0 - x[i, 0]) * n0 + (q1 - x[i, 1]) * n1
    aj = (q0 - x[j, 0]) * n0 + (q1 - x[j, 1]) * n1
    if dim == 3:
        ai += (q2 - x[i, 2]) * n2
        aj += (q2 - x[j, 2]) * n2
    if ai <= 0.0 or aj <= 0.0:
        return -1.0, -1.0
    return ai, aj


@njit(cache=True)
def mirror_pair(x, m, rho, i, j, plane_n, plane_d, r2, dim):
    """Squared mirror distance ``r_m^2 = r_ij^2 + 4 a_i a_j`` (m^2; -1: no mirror) and the
    weight ``f = (a_i + a_j) / max(|a_i - a_j|, s_ij)`` of the mirror term
    (``s_ij`` the mean particle spacing ``V^(1/dim)``; module docstring)."""
    ai, aj = mirror_depths(x, i, j, plane_n, plane_d, dim)
    if ai <= 0.0:
        return -1.0, 0.0
    s = 0.5 * ((m[i] / rho[i]) ** (1.0 / dim) + (m[j] / rho[j]) ** (1.0 / dim))
    da = abs(ai - aj)
    if da < s:
        da = s
    return r2 + 4.0 * ai * aj, (ai + aj) / da


@njit(cache=True)
def _first_by_position(x, i, j, dim):
    """Whether particle i comes before j by position, x then y then z (by row where the
    positions are the same): an order that a renumbering of the rows leaves as it is."""
    for d in range(dim):
        if x[i, d] != x[j, d]:
            return x[i, d] < x[j, d]
    return i <= j


@njit(cache=True)
def mirror_pair_symmetric(x, m, rho, i, j, plane_n, plane_d, r2, dim):
    """:func:`mirror_pair` evaluated with the pair's particles in one order, the one of
    them first by position (x, then y, then z) first: the same bits in row i and in row j,
    and after any renumbering of the rows (a neighbour build reorders them; the pairs it
    carries keep their bits), so a pair's mirror term is counted in both rows or in neither.

    :func:`mirror_pair` is symmetric in i and j only to round-off (the plane point ``q`` of
    :func:`mirror_depths` is summed in the row's order).  Where a depth is zero in exact
    arithmetic — a particle on the pair's common plane, as at an edge of a lattice block,
    one particle on a side face (normal -x), the other on the bottom face (normal -z) — the
    two rows can round it to opposite signs: one row then adds a mirror term of weight
    ``f ~ 0.7`` that the other lacks, and ``sum_i m_i dh_i != 0`` (measured on the tiny
    weld's wall with the lagged conduction: docs/results.md, issue 17, ninth pass).
    ``r_m^2 = r^2 + 4 a_i a_j`` and ``f`` are symmetric expressions of (a_i, a_j), so the
    values of one order serve both rows."""
    if _first_by_position(x, i, j, dim):
        return mirror_pair(x, m, rho, i, j, plane_n, plane_d, r2, dim)
    return mirror_pair(x, m, rho, j, i, plane_n, plane_d, r2, dim)


def surface_planes(x, m, rho, heat_bc, nbr_start, nbr_idx, h, kernel, w_norm, out_n, out_d,
                   rows=None):
    """Local surface plane of every free particle whose conduction support is truncated.

    Outward normal ``n_i = -g_i/|g_i|``, ``g_i = sum_j V_j grad_i W_ij`` over the particles
    that conduct (free and fixed; adiabatic ones and empty space are what is missing) — the
    gradient of the Shepard sum, which by the divergence theorem points into the body.  The
    plane lies half a particle spacing beyond the outermost neighbour along n:
    ``d_i = max_j (x_j - x_i) . n_i + V_i^(1/dim) / 2`` (exact on a lattice surface, where
    the top layer is dx/2 below the body's edge).  A particle with ``|g_i| h <
    PLANE_GRAD_MIN`` gets ``d_i = 0`` (no plane); so do fixed and adiabatic particles.

    Parameters
    ----------
    x : (n, dim) float64, m;  m : (n,) kg;  rho : (n,) kg/m^3;  heat_bc : (n,) int8.
    nbr_start : (n+1,) int64;  nbr_idx : (nnz,) int32.
    h : float, m;  kernel : int;  w_norm : float.
    out_n : (n, dim) float64 — unit outward normal (zero without a plane).
    out_d : (n,) float64, m — depth of the particle below its plane (0: no plane).
    rows : (n,) int8 or None — only the rows where it is nonzero are written (the others
        keep their values); None: every row.
    """
    _surface_planes(x, m, rho, heat_bc, nbr_start, nbr_idx, h, kernel, w_norm, out_n, out_d,
                    _ALL_ROWS if rows is None else rows)


@njit(cache=True, parallel=True)
def _surface_planes(x, m, rho, heat_bc, nbr_start, nbr_idx, h, kernel, w_norm, out_n, out_d,
                    rows):
    n, dim = x.shape
    r2max = support_radius2(h)
    every = rows.shape[0] == 0
    for i in prange(n):
        if not every and rows[i] == 0:
            continue
        out_d[i] = 0.0
        for d in range(dim):
            out_n[i, d] = 0.0
        if heat_bc[i] != HEAT_FREE:
            continue
        g0 = 0.0
        g1 = 0.0
        g2 = 0.0
        for kk in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[kk]
            if j == i or heat_bc[j] == HEAT_ADIABATIC:
                continue
            xij0 = x[i, 0] - x[j, 0]
            xij1 = x[i, 1] - x[j, 1]
            xij2 = x[i, 2] - x[j, 2] if dim == 3 else 0.0
            r2 = xij0 * xij0 + xij1 * xij1 + xij2 * xij2
            if r2 >= r2max:
                continue
            w = m[j] / rho[j] * kernel_dw_over_r(r2 ** 0.5, h, w_norm, kernel)
            g0 += w * xij0
            g1 += w * xij1
            g2 += w * xij2
        gn = (g0 * g0 + g1 * g1 + g2 * g2) ** 0.5
        if gn * h < PLANE_GRAD_MIN:
            continue
        n0 = -g0 / gn
        n1 = -g1 / gn
        n2 = -g2 / gn
        top = 0.0
        for kk in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[kk]
            if heat_bc[j] == HEAT_ADIABATIC:
                continue
            xji0 = x[j, 0] - x[i, 0]
            xji1 = x[j, 1] - x[i, 1]
            xji2 = x[j, 2] - x[i, 2] if dim == 3 else 0.0
            if xji0 * xji0 + xji1 * xji1 + xji2 * xji2 >= r2max:
                continue
            s = xji0 * n0 + xji1 * n1 + xji2 * n2
            if s > top:
                top = s
        out_d[i] = top + 0.5 * (m[i] / rho[i]) ** (1.0 / dim)
        out_n[i, 0] = n0
        out_n[i, 1] = n1
        if dim == 3:
            out_n[i, 2] = n2


def laplacian_normalisation(x, m, rho, heat_bc, plane_n, plane_d, nbr_start, nbr_idx, h,
                            kernel, w_norm, out_c, rows=None):
    """Scalar normalisation of the second-derivative sum of every free particle [CBC99]:

        c_i = dim / ( sum_j V_j x_ij . grad_i W_ij  +  sum_mirrors V_j F(r_m) r_m^2 )

    over the particles that conduct and the mirror images of :func:`mirror_depths` (i's own
    image among them).  The sum is the trace of the second moment
    ``A_i = sum_j V_j (-F_ij) x_ij x_ij`` with which the pair sum takes the Laplacian of a
    quadratic (``A_i : H``); its continuum value is ``I``, on a lattice at h = 1.3 dx
    0.979 I (Wendland C2), so without c the bulk conducts 2.1 % too little at any
    resolution.  Fixed and adiabatic particles get c = 1.

    out_c : (n,) float64 (-).
    rows : (n,) int8 or None — only the rows where it is nonzero are written; None: all.
    """
    _laplacian_normalisation(x, m, rho, heat_bc, plane_n, plane_d, nbr_start, nbr_idx, h,
                             kernel, w_norm, out_c, _ALL_ROWS if rows is None else rows)


@njit(cache=True, parallel=True)
def _laplacian_normalisation(x, m, rho, heat_bc, plane_n, plane_d, nbr_start, nbr_idx, h,
                             kernel, w_norm, out_c, rows):
    n, dim = x.shape
    r2max = support_radius2(h)
    every = rows.shape[0] == 0
    for i in prange(n):
        if not every and rows[i] == 0:
            continue
        out_c[i] = 1.0
        if heat_bc[i] != HEAT_FREE:
            continue
        tr = 0.0
        di = plane_d[i] if plane_d.shape[0] > 0 else 0.0
        if di > 0.0:
            # i's own image, a distance 2 d_i away (no heat flows to it, but it is part of
            # the mirrored support and so of the moment)
            rm2 = 4.0 * di * di
            if rm2 < r2max:
                tr -= m[i] / rho[i] * kernel_dw_over_r(rm2 ** 0.5, h, w_norm, kernel) * rm2
        for kk in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[kk]
            if j == i or heat_bc[j] == HEAT_ADIABATIC:
                continue
            r2 = 0.0
            for d in range(dim):
                dd = x[i, d] - x[j, d]
                r2 += dd * dd
            if r2 >= r2max:
                continue
            Vj = m[j] / rho[j]
            tr -= Vj * kernel_dw_over_r(r2 ** 0.5, h, w_norm, kernel) * r2
            if heat_bc[j] == HEAT_FREE:
                ai, aj = mirror_depths(x, i, j, plane_n, plane_d, dim)
                rm2 = r2 + 4.0 * ai * aj
                if ai > 0.0 and rm2 < r2max:
                    tr -= Vj * kernel_dw_over_r(rm2 ** 0.5, h, w_norm, kernel) * rm2
        if tr > 0.0:
            out_c[i] = dim / tr


@njit(cache=True, parallel=True)
def heat_rates(x, m, rho, T, k, heat_bc, plane_n, plane_d, norm_c, nbr_start, nbr_idx, h,
               kernel, w_norm, out_dh):
    """dh/dt by conduction for every free particle ([CM99] eq. 4.5, with the surface mirror
    terms of the module docstring where ``plane_d`` is given).

    Parameters
    ----------
    x : (n, dim) float64, m;  m : (n,) float64, kg;  rho : (n,) float64, kg/m^3.
    T : (n,) float64, K — for fixed particles the temperature they show their neighbours
        (``sph_server.fluid.boundary.wall_temperatures`` or their own);  k : (n,) float64,
        W/(m K);  heat_bc : (n,) int8.
    plane_n : (n, dim) float64;  plane_d : (n,) float64, m — from :func:`surface_planes`;
        ``plane_d`` of length 0: no mirror terms (the plain [CM99] sum).
    norm_c : (n,) float64 — :func:`laplacian_normalisation`; a pair (i, j) of free
        particles is weighted (c_i + c_j)/2, a free i with a fixed j c_i; length 0: no
        normalisation.
    nbr_start : (n+1,) int64;  nbr_idx : (nnz,) int32.
    h : float, m;  kernel : int;  w_norm : float — kernel normalisation.
    out_dh : (n,) float64, W/kg — zero for fixed and adiabatic particles.
    """
    n, dim = x.shape
    eta2 = HEAT_ETA2 * h * h
    r2max = support_radius2(h)
    mirror = plane_d.shape[0] > 0
    normalise = norm_c.shape[0] > 0
    for i in prange(n):
        out_dh[i] = 0.0
        if heat_bc[i] != HEAT_FREE:
            continue
        acc = 0.0
        surf_i = mirror and plane_d[i] > 0.0
        c_i = norm_c[i] if normalise else 1.0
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
            F = kernel_dw_over_r(r2 ** 0.5, h, w_norm, kernel)
            # the same pair term is written out in sph_server.fluid.wcsph.fluid_rates: a shared
            # function, even inlined, made that pair loop 30 % slower (benchmarks/sph_step.py)
            q = heat_pair(m[j], rho[i], rho[j], k[i], k[j], T[i], T[j], F, r2, eta2)
            if heat_bc[j] == HEAT_FREE:
                if surf_i or (mirror and plane_d[j] > 0.0):
                    rm2, f = mirror_pair(x, m, rho, i, j, plane_n, plane_d, r2, dim)
                    if 0.0 < rm2 < r2max:
                        Fm = kernel_dw_over_r(rm2 ** 0.5, h, w_norm, kernel)
                        q += f * heat_pair(m[j], rho[i], rho[j], k[i], k[j], T[i], T[j], Fm,
                                           rm2, eta2)
                if normalise:
                    q *= 0.5 * (c_i + norm_c[j])   # (c_i + c_j)/2 between free particles
            elif normalise:
                q *= c_i                           # c_i towards a fixed one
            acc += q
        out_dh[i] = acc


@njit(cache=True, parallel=True)
def thermal_fields(h, material, params_table, out_T, out_k, out_c):
    """T(h), k(T), c(T) of every particle through ``sph_server.heat.enthalpy``.

    h : (n,) float64 J/kg;  material : (n,) int8 index into params_table;
    params_table : (n_materials, N_THERMO) float64 (rows from ``thermo_params``);
    out_T : (n,) K;  out_k : (n,) W/(m K);  out_c : (n,) J/(kg K).
    """
    for i in prange(h.shape[0]):
        prm = params_table[material[i]]
        Ti = temperature_from_enthalpy(h[i], prm)
        out_T[i] = Ti
        out_k[i] = conductivity(Ti, prm)
        out_c[i] = heat_capacity(Ti, prm)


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
