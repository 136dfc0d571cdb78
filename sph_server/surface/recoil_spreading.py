"""Recoil pressure on the melt, the numba kernels of
:class:`sph_server.surface.recoil_pressure.RecoilPressure`: which particles evaporate now,
their surface layer, their eq. 4 → eqs. 5, 2 (:mod:`sph_server.surface.recoil`), and where
their force goes.

Where the pressure acts: F_i = p_s,i A of each evaporating surface particle is spread over
the liquid surface particles j in reach of i (i among them) whose surface faces the same way,
along their own inward normal,

    f_j = F_i w_ij V_j / Σ_k w_ik V_k,        a_j += −f_j n̂_j / m_j,

with w_ij = W(|x_i − x_j|, h) within 2h (``"particle"``), or w_ij = 1 within r_A = sqrt(A/π)
(3D; A/2 in 2D) (``"spot"``). With ``[physics] recoil_reach_m`` = R set (``"particle"``
only), the reach is a fixed physical distance instead of the kernel's 2h, whatever dx:

    w_ij = W(|x_i − x_j|, h_R),   h_R = R / 2,

so receivers within R take part (R = 2h gives the default's weights). Beyond the neighbour
list's reach (R > 2h) the receivers come from a radius search over the mobile particles
(:func:`_spread_pairs`), with the symmetry planes' mirror images of every receiver taken
explicitly, as the ghost tail does within 2h + skin. Σ_j f_j = F_i exactly, so the force on the melt is ∫ p_s dA;
the volume weights V_j = m_j/ρ_j (as the heat sources' ζ_s, paper eq. 10) give every
receiver of one source the same acceleration whatever its mass. For a flat surface under a
uniform flux the pressure on every receiver away from the region's edge is p_s
(tests/physics/test_recoil_force.py).
"""

from __future__ import annotations

import math

from numba import njit

from sph_server.base.kernels import distance2, kernel_w, norm2
from sph_server.heat.enthalpy import H_EV0, H_V
from sph_server.surface.recoil import evaporation_power_one, surface_state_one


#: a receiver's normal must lie within 60° of the evaporating particle's (the same face)
FACING_COS = 0.5


@njit(cache=True)
def _candidates(enthalpy, dh, phase, mobile, material, thermo, mode_increment, out):
    """out[i] = mobile liquid particle on the evaporation plateau that evaporates now."""
    n = 0
    for i in range(enthalpy.shape[0]):
        p = thermo[material[i]]
        ok = mobile[i] != 0 and phase[i] == 1 and p[H_EV0] <= enthalpy[i] < p[H_EV0] + p[H_V]
        if ok:
            ok = dh[i] > 0.0 if mode_increment else enthalpy[i] > p[H_EV0]
        out[i] = ok
        if ok:
            n += 1
    return n


@njit(cache=True)
def _mark_reach_csr(cand, mobile, nbr_start, nbr_idx, out):
    """out = cand ∪ mobile neighbours (in the list) of cand."""
    for i in range(cand.shape[0]):
        if cand[i]:
            out[i] = True
            for k in range(nbr_start[i], nbr_start[i + 1]):
                j = nbr_idx[k]
                if mobile[j] != 0:
                    out[j] = True


@njit(cache=True)
def _mark_reach_radius(cand_idx, sel, x, radius, out):
    """out[j] = True for j in sel within radius of some cand_idx particle (brute force)."""
    r2max = radius * radius
    for q in range(sel.shape[0]):
        j = sel[q]
        for k in range(cand_idx.shape[0]):
            i = cand_idx[k]
            r2 = distance2(x, i, x, j)
            if r2 < r2max:
                out[j] = True
                break


@njit(cache=True)
def _sources(idx, is_surface, normal, enthalpy, dh, m, material, thermo, recoil, area, dt,
             mode_increment, q_out, F_out, T_out, p_out):
    """Eq. 4 (or its rate form) → eqs. 5, 2 for the candidate particles idx.

    q_out[k] (W), F_out[k] = p_s A (N); 0 where idx[k] is not on the surface or has no
    normal. Returns the number of evaluations where eq. 5 had no root."""
    n_unconverged = 0
    for k in range(idx.shape[0]):
        i = idx[k]
        q_out[k] = 0.0
        F_out[k] = 0.0
        if not is_surface[i] or norm2(normal, i) == 0.0:
            continue
        mat = material[i]
        if mode_increment:
            q = m[i] * max(dh[i], 0.0)
        else:
            q = evaporation_power_one(enthalpy[i], m[i], dt, thermo[mat, H_EV0], thermo[mat, H_V])
        if q <= 0.0:
            continue
        T_s, p_s, ok = surface_state_one(q, area, recoil[mat])
        if not ok:
            n_unconverged += 1
        q_out[k] = q
        F_out[k] = p_s * area
        T_out[i] = T_s
        p_out[i] = p_s
    return n_unconverged


@njit(cache=True)
def _facing(normal, i, j):
    """n̂_i · n̂_j > cos 60°: j's surface faces the same way as i's."""
    c = 0.0
    for d in range(normal.shape[1]):
        c += normal[i, d] * normal[j, d]
    return c > FACING_COS


@njit(cache=True)
def _push(j, f, m, normal, area_lattice, a, p_out):
    """Receiver j takes the force f (N) along its inward normal: a_j −= f n̂_j / m_j."""
    for d in range(normal.shape[1]):
        a[j, d] -= f / m[j] * normal[j, d]
    p_out[j] += f / area_lattice


@njit(cache=True)
def _spread_kernel(idx, F, recv, normal, x, m, rho, nbr_start, nbr_idx, h, w_norm, kernel,
                   area_lattice, a, p_out):
    """f_j = F_i W_ij V_j / Σ_k W_ik V_k over receivers j ∈ {i} ∪ list neighbours within 2h
    whose surface faces the same way (:func:`_facing`)."""
    for k in range(idx.shape[0]):
        if F[k] <= 0.0:
            continue
        i = idx[k]
        S = kernel_w(0.0, h, w_norm, kernel) * m[i] / rho[i]
        for q in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[q]
            if recv[j] and _facing(normal, i, j):
                S += kernel_w(math.sqrt(distance2(x, i, x, j)), h, w_norm, kernel) * m[j] / rho[j]
        c = F[k] / S
        _push(i, c * kernel_w(0.0, h, w_norm, kernel) * m[i] / rho[i], m, normal, area_lattice,
              a, p_out)
        for q in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[q]
            if recv[j] and _facing(normal, i, j):
                f = c * kernel_w(math.sqrt(distance2(x, i, x, j)), h, w_norm, kernel) * m[j] / rho[j]
                if f > 0.0:
                    _push(j, f, m, normal, area_lattice, a, p_out)


@njit(cache=True)
def _spread_tophat(idx, F, recv_idx, normal, x, m, rho, radius, area_lattice, a, p_out):
    """f_j = F_i V_j / Σ_k V_k over the receivers recv_idx within radius of i (i among them)."""
    r2max = radius * radius
    for k in range(idx.shape[0]):
        if F[k] <= 0.0:
            continue
        i = idx[k]
        S = 0.0
        for q in range(recv_idx.shape[0]):
            j = recv_idx[q]
            if distance2(x, i, x, j) < r2max and _facing(normal, i, j):
                S += m[j] / rho[j]
        c = F[k] / S
        for q in range(recv_idx.shape[0]):
            j = recv_idx[q]
            if distance2(x, i, x, j) < r2max and _facing(normal, i, j):
                _push(j, c * m[j] / rho[j], m, normal, area_lattice, a, p_out)


@njit(cache=True)
def _image_w(i, j, s, signs, normal, x, h, w_norm, kernel):
    """W(|x_i − S_s x_j|, h) for the receiver j seen through the mirror S_s = diag(signs[s])
    (s = 0: itself); −1 where its mirrored surface does not face the same way
    (n̂_i · S_s n̂_j ≤ cos 60°)."""
    c = 0.0
    r2 = 0.0
    for d in range(x.shape[1]):
        c += normal[i, d] * signs[s, d] * normal[j, d]
        dd = x[i, d] - signs[s, d] * x[j, d]
        r2 += dd * dd
    if c > FACING_COS:
        return kernel_w(math.sqrt(r2), h, w_norm, kernel)
    return -1.0


@njit(cache=True)
def _spread_pairs(idx, F, pair_start, pair_j, pair_img, signs, recv, normal, x, m, rho, h,
                  w_norm, kernel, area_lattice, a, p_out):
    """f_j = F_i W(|x_i − σ x_j|, h) V_j / Σ W V over the pairs (i, j, σ) of a radius search.

    Parameters
    ----------
    idx : (nc,) int64 — the candidates i (real rows); F : (nc,) float64, N — their F_i.
    pair_start : (nc + 1,) int64 — CSR offsets: the pairs of candidate idx[k] are
        pair_start[k] .. pair_start[k + 1].
    pair_j : (np,) int64 — the receiver j of each pair (a real row).
    pair_img : (np,) int64 — the row of ``signs`` of each pair: the receiver stands at
        σ x_j with normal σ n̂_j (σ = signs[pair_img], +-1 per axis; row 0 is the identity).
        The mirror image σj of a real j is the full body's particle across the symmetry
        planes; its push f along −σ n̂_j, mirrored back onto j, is f along −n̂_j (as the
        ghost tail folds its rates onto the sources).
    signs : (M, dim) float64.
    recv : (n,) bool — surface particles that may receive; normal : (n, dim) float64.
    x (n, dim) m, m (n,) kg, rho (n,) kg/m^3; h (m), w_norm, kernel: W's smoothing length
        (R / 2), normalisation and code. a (n, dim) m/s^2 and p_out (n,) Pa: added to.
    """
    for k in range(idx.shape[0]):
        if F[k] <= 0.0:
            continue
        i = idx[k]
        S = 0.0
        for q in range(pair_start[k], pair_start[k + 1]):
            j = pair_j[q]
            if recv[j]:
                w = _image_w(i, j, pair_img[q], signs, normal, x, h, w_norm, kernel)
                if w >= 0.0:
                    S += w * m[j] / rho[j]
        if S <= 0.0:
            continue
        cF = F[k] / S
        for q in range(pair_start[k], pair_start[k + 1]):
            j = pair_j[q]
            if recv[j]:
                w = _image_w(i, j, pair_img[q], signs, normal, x, h, w_norm, kernel)
                if w >= 0.0:
                    f = cF * w * m[j] / rho[j]
                    if f > 0.0:
                        _push(j, f, m, normal, area_lattice, a, p_out)
