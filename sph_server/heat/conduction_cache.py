"""Incremental geometry of the heat conduction sum (``sph_server.heat.heat_conduction``):
which rows moved or changed their surface plane since a reference copy, and the conduction
pairs of the rows that did not (:func:`rigid_pairs`), each computed as the pair loops compute
it, so a loop that takes them from here sums the same numbers in the same order; and which rows
of a new neighbour list see, bit for bit and in order, the support a row of the old list saw
(:func:`same_support`), so that a build carries their geometry over (:func:`rigid_pairs`'
``carry``).

A moving (elastic) solid: every solid row moves a little at every step, so none of the above
would hold for it.  With ``[solver] solid_conduction_tolerance = tau > 0`` the conduction
sees each solid particle at a lagged position and density ``(x~, rho~)`` that follow the
particle only when it has moved on by more than ``tau dx`` or its density by more than
``tau_rho rho~`` (:func:`follow_lagged`; ``tau_rho`` = ``[solver]
solid_conduction_density_tolerance``, tau where not given); every other particle is seen
where it is.  The
conduction term is then exactly the one above evaluated on the lagged configuration (the
geometry of a row whose support kept its lagged state is carried bit for bit, as a rigid
row's), with the live densities in each pair's ``m_j / (rho_i rho_j)``
(:func:`heat_rates_listed`).  Error admitted, against the same sum at the live positions:

* a pair's distance: ``|r~_ij - r_ij| <= 2 tau dx``, so its kernel weight
  ``F = (1/r) dW/dr`` moves by ``|d ln F/dq| 2 tau dx / h`` relative (``q = r/h``); for
  Wendland C2 ``F ∝ (1 - q/2)^3``, ``|d ln F/dq| = 1.5/(1 - q/2)``: 2.4 at the nearest
  neighbour (q = 1/1.3), a relative error <= 3.75 tau there, growing towards the edge of
  the support where F itself vanishes as ``(1 - q/2)^3``;
* the volumes ``V_j = m_j / rho~_j`` of the normalisation, the planes and the mirror weights:
  <= tau_rho relative;
* pairs within 2h of the lagged positions that the neighbour list (built and checked on the
  live ones) lacks: their live distance is >= 2h, so ``r~ >= 2h - 2 tau dx``, where
  ``F / F(0) <= (tau dx / h)^3``;

so each row's conduction rate errs by O(tau + tau_rho) of its own size.  Each pair's weight is a
function of ``x~_i, x~_j`` and the lagged states of their supports only, the same in row i
and in row j (r^2, F and the mirror terms bit for bit: the mirror terms are evaluated in
one order per pair, :func:`~sph_server.heat.heat_conduction.mirror_pair_symmetric`, since
``mirror_pair`` in each row's order can count a mirror term in one row only where a depth is
zero in exact arithmetic, as at a lattice block's edge), so the sum stays pairwise
antisymmetric and ``sum_i m_i dh_i = 0`` to round-off.

The density lag is where the runs show the error acting (docs/results.md, issue 17, ninth
pass): with tau = tau_rho = 0.05 the tiny weld's elastic plate ends 100 um up, with
tau = 0.05, tau_rho = 0.005 within the ray-seed spread of the live conduction."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from sph_server.base.kernels import kernel_dw_over_r, support_radius2
from sph_server.base.particles import HEAT_ADIABATIC, HEAT_FREE
from sph_server.heat.heat_conduction import (HEAT_ETA2, heat_pair, listed_row_dh, mirror_depths,
                                             mirror_pair, mirror_pair_symmetric)

#: "every row" for the rows of the normalisation in :func:`rigid_pairs`
_NO_ROWS = np.zeros(0, dtype=np.int8)


@njit(cache=True)
def mark_changed(x, m, rho, heat_bc, x_ref, m_ref, rho_ref, bc_ref, changed):
    """changed[i] = 1 where x, m, rho or heat_bc of row i differ from the reference copies
    (bit for bit; rows already marked stay marked); returns the count of marked rows.

    x, x_ref : (n, dim) float64;  m, rho, m_ref, rho_ref : (n,) float64;
    heat_bc, bc_ref : (n,) int8;  changed : (n,) int8, updated."""
    n, dim = x.shape
    count = 0
    for i in range(n):
        if changed[i] == 0:
            same = m[i] == m_ref[i] and rho[i] == rho_ref[i] and heat_bc[i] == bc_ref[i]
            for d in range(dim):
                same = same and x[i, d] == x_ref[i, d]
            if not same:
                changed[i] = 1
        count += changed[i]
    return count


@njit(cache=True)
def plane_changed(plane_n, plane_d, n_ref, d_ref, changed):
    """changed[i] = 1 where row i has a plane other than the reference copy's, bit for bit
    (rows already marked stay marked); returns the count of marked rows.

    plane_n, n_ref : (n, dim);  plane_d, d_ref : (n,);  changed : (n,) int8."""
    n, dim = plane_n.shape
    count = 0
    for i in range(n):
        if changed[i] == 0:
            same = plane_d[i] == d_ref[i]
            for d in range(dim):
                same = same and plane_n[i, d] == n_ref[i, d]
            if not same:
                changed[i] = 1
        count += changed[i]
    return count


@njit(cache=True, parallel=True)
def _rigid_pairs(x, m, rho, heat_bc, plane_n, plane_d, nbr_start, nbr_idx, h, kernel, w_norm,
                 want, write, pair_start, mirror_start, pair_j, pair_F, pair_r2, pair_m,
                 mirror_f, mirror_F, mirror_r2, norm_rows, out_c, symmetric):
    """Count (``write`` False: pair_start[i + 1], mirror_start[i + 1] = row i's counts) or
    write the rigid pairs of the rows in ``want`` (:func:`rigid_pairs`); with ``write`` and
    ``out_c`` not empty, also the Laplacian normalisation of the rows in ``norm_rows`` (empty:
    every row) into ``out_c``, by the arithmetic of
    :func:`sph_server.heat.heat_conduction._laplacian_normalisation` on the distances and
    kernel gradients the pairs take (one pass over each row's list for both); ``symmetric``:
    the mirror terms by :func:`~sph_server.heat.heat_conduction.mirror_pair_symmetric`."""
    n, dim = x.shape
    r2max = support_radius2(h)
    mirror = plane_d.shape[0] > 0
    do_norm = write and out_c.shape[0] > 0
    every = norm_rows.shape[0] == 0
    for i in prange(n):
        norm_i = do_norm and (every or norm_rows[i] != 0)
        pairs_i = want[i] != 0
        if norm_i:
            out_c[i] = 1.0
        if heat_bc[i] != HEAT_FREE or not (norm_i or pairs_i):
            continue
        tr = 0.0
        if norm_i:
            di = plane_d[i] if mirror else 0.0
            if di > 0.0:
                # i's own image (as _laplacian_normalisation)
                rm2 = 4.0 * di * di
                if rm2 < r2max:
                    tr -= m[i] / rho[i] * kernel_dw_over_r(rm2 ** 0.5, h, w_norm, kernel) * rm2
        surf_i = mirror and plane_d[i] > 0.0
        p = pair_start[i] if write else 0
        q = mirror_start[i] if write else 0
        for kk in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[kk]
            if heat_bc[j] == HEAT_ADIABATIC:
                continue
            xij0 = x[i, 0] - x[j, 0]
            xij1 = x[i, 1] - x[j, 1]
            xij2 = x[i, 2] - x[j, 2] if dim == 3 else 0.0
            r2 = xij0 * xij0 + xij1 * xij1 + xij2 * xij2
            if r2 >= r2max:
                continue
            F = kernel_dw_over_r(r2 ** 0.5, h, w_norm, kernel) if write else 0.0
            if norm_i and j != i:
                Vj = m[j] / rho[j]
                tr -= Vj * F * r2
                if heat_bc[j] == HEAT_FREE:
                    ai, aj = mirror_depths(x, i, j, plane_n, plane_d, dim)
                    rm2n = r2 + 4.0 * ai * aj
                    if ai > 0.0 and rm2n < r2max:
                        tr -= Vj * kernel_dw_over_r(rm2n ** 0.5, h, w_norm, kernel) * rm2n
            if not pairs_i:
                continue
            has_mirror = False
            rm2 = -1.0
            f = 0.0
            if heat_bc[j] == HEAT_FREE and (surf_i or (mirror and plane_d[j] > 0.0)):
                if symmetric:
                    rm2, f = mirror_pair_symmetric(x, m, rho, i, j, plane_n, plane_d, r2, dim)
                else:
                    rm2, f = mirror_pair(x, m, rho, i, j, plane_n, plane_d, r2, dim)
                has_mirror = 0.0 < rm2 < r2max
            if write:
                pair_j[p] = j
                pair_r2[p] = r2
                pair_F[p] = F
                pair_m[p] = -1
                if has_mirror:
                    pair_m[p] = q
                    mirror_r2[q] = rm2
                    mirror_f[q] = f
                    mirror_F[q] = kernel_dw_over_r(rm2 ** 0.5, h, w_norm, kernel)
            p += 1
            if has_mirror:
                q += 1
        if norm_i and tr > 0.0:
            out_c[i] = dim / tr
        if pairs_i and not write:
            pair_start[i + 1] = p
            mirror_start[i + 1] = q


def rigid_pairs(x, m, rho, heat_bc, plane_n, plane_d, nbr_start, nbr_idx, h, kernel, w_norm,
                want, carry=None, norm=None, symmetric=False):
    """The conduction pairs of the free rows in ``want``, listed for a loop that keeps them
    while nothing near those rows moves: every j of row i's neighbour list that conducts
    and lies within 2h, in list order, with ``r2 = |x_ij|^2`` and ``F = (1/r) dW/dr``, and,
    where the pair has a mirror term (heat_conduction's module docstring), its ``r_m^2``, weight
    ``f`` and ``F(r_m)`` — each computed as the pair loops compute it, so a loop that takes
    them from here sums the same numbers in the same order.

    x : (n, dim) float64, m;  m, rho : (n,) float64;  heat_bc : (n,) int8;
    plane_n (n, dim), plane_d (n,) or empty —
    :func:`sph_server.heat.heat_conduction.surface_planes`;
    nbr_start, nbr_idx : the CSR list;  want : (n,) int8 — rows to list.

    Returns ``cached (n,) int8`` (the rows listed), ``pair_start (n+1,) int64``, ``pair_j
    (P,) int32``, ``pair_F (P,)``, ``pair_r2 (P,)`` m^2, ``pair_m (P,) int32`` (the pair's
    mirror term, -1: none), ``mirror_f (M,)``, ``mirror_F (M,)``, ``mirror_r2 (M,)`` m^2.

    carry : None or ``(rows (n,) int8, origin (n,) int64, old)`` — the rows of ``want``
    marked in ``rows`` take their pairs from ``old``, the tuple this function returned for
    the reference of :func:`same_support` (row i from row ``origin[i]`` of it, j from row i's
    list): the same numbers as computing them, for rows that :func:`same_support` marked
    with the planes and whose origin rows were listed and still in use.

    norm : None or ``(rows (n,) int8 or None, out_c (n,) float64)`` — also write the Laplacian
    normalisation of ``rows`` (None: every row) into ``out_c``, as
    :func:`sph_server.heat.heat_conduction.laplacian_normalisation` does (the same arithmetic,
    in the pass that lists the pairs: the distances and kernel gradients once).

    symmetric : the mirror terms by
    :func:`~sph_server.heat.heat_conduction.mirror_pair_symmetric` (the same bits in both
    rows of a pair, as :func:`heat_rates_listed` with ``symmetric_mirror``); False: by
    ``mirror_pair``, as the melt's loop computes them."""
    n = x.shape[0]
    want = np.logical_and(want != 0, heat_bc == HEAT_FREE).astype(np.int8)
    pair_start = np.zeros(n + 1, dtype=np.int64)
    mirror_start = np.zeros(n + 1, dtype=np.int64)
    e1, ei = np.empty(0), np.empty(0, dtype=np.int32)
    compute = want
    if carry is not None:
        rows, origin, old = carry
        rows = np.logical_and(rows != 0, want != 0).astype(np.int8)
        compute = np.logical_and(want != 0, rows == 0).astype(np.int8)
        _, start0, _, F0, r20, m0, mf0, mF0, mr20 = old
        r2max = support_radius2(h)
        _carry_pairs(x, heat_bc, nbr_start, nbr_idx, rows, origin, r2max, False, pair_start,
                     mirror_start, ei, e1, e1, ei, e1, e1, e1, start0, F0, r20, m0, mf0, mF0,
                     mr20)
    _rigid_pairs(x, m, rho, heat_bc, plane_n, plane_d, nbr_start, nbr_idx, h, kernel, w_norm,
                 compute, False, pair_start, mirror_start, ei, e1, e1, ei, e1, e1, e1,
                 _NO_ROWS, e1, symmetric)
    np.cumsum(pair_start, out=pair_start)
    np.cumsum(mirror_start, out=mirror_start)
    P, M = int(pair_start[-1]), int(mirror_start[-1])
    pair_j, pair_m = np.empty(P, dtype=np.int32), np.empty(P, dtype=np.int32)
    pair_F, pair_r2 = np.empty(P), np.empty(P)
    mirror_f, mirror_F, mirror_r2 = np.empty(M), np.empty(M), np.empty(M)
    norm_rows, out_c = (_NO_ROWS, e1) if norm is None else norm
    if norm_rows is None:
        norm_rows = _NO_ROWS
    _rigid_pairs(x, m, rho, heat_bc, plane_n, plane_d, nbr_start, nbr_idx, h, kernel, w_norm,
                 compute, True, pair_start, mirror_start, pair_j, pair_F, pair_r2, pair_m,
                 mirror_f, mirror_F, mirror_r2, norm_rows, out_c, symmetric)
    if carry is not None:
        _carry_pairs(x, heat_bc, nbr_start, nbr_idx, rows, origin, r2max, True, pair_start,
                     mirror_start, pair_j, pair_F, pair_r2, pair_m, mirror_f, mirror_F,
                     mirror_r2, start0, F0, r20, m0, mf0, mF0, mr20)
    return (want, pair_start, pair_j, pair_F, pair_r2, pair_m, mirror_f, mirror_F,
            mirror_r2)


@njit(cache=True)
def _next_in_support(x, i, nbr_idx, k, end, r2max):
    """The first list entry of row i from position k on that lies within 2h (r2 computed as
    the pair loops compute it); returns (j, next k), j = -1 when the row has no more."""
    dim = x.shape[1]
    while k < end:
        j = nbr_idx[k]
        k += 1
        xij0 = x[i, 0] - x[j, 0]
        xij1 = x[i, 1] - x[j, 1]
        xij2 = x[i, 2] - x[j, 2] if dim == 3 else 0.0
        if xij0 * xij0 + xij1 * xij1 + xij2 * xij2 < r2max:
            return j, k
    return -1, k


@njit(cache=True)
def _same_bits(xb, mb, rhob, bc, pnb, pdb, j, xb0, mb0, rhob0, bc0, pnb0, pdb0, j0, planes):
    """Particle j now and particle j0 of the reference hold the same bits in every input of
    the geometry (x, m, rho, heat_bc; the plane too where ``planes``)."""
    if mb[j] != mb0[j0] or rhob[j] != rhob0[j0] or bc[j] != bc0[j0]:
        return False
    for d in range(xb.shape[1]):
        if xb[j, d] != xb0[j0, d]:
            return False
    if planes:
        if pdb[j] != pdb0[j0]:
            return False
        for d in range(pnb.shape[1]):
            if pnb[j, d] != pnb0[j0, d]:
                return False
    return True


@njit(cache=True, parallel=True)
def _same_support(x, xb, mb, rhob, bc, pnb, pdb, nbr_start, nbr_idx, x0, xb0, mb0, rhob0, bc0,
                  pnb0, pdb0, start0, idx0, origin, ok, r2max, planes, out, unchanged):
    n = out.shape[0]
    count = 0
    n_map = origin.shape[0]
    fast = unchanged.shape[0] > 0
    for i in prange(n):
        out[i] = 0
        o = origin[i] if i < n_map else -1
        if o < 0 or ok[o] == 0 or i + 1 >= nbr_start.shape[0]:
            continue
        if not _same_bits(xb, mb, rhob, bc, pnb, pdb, i, xb0, mb0, rhob0, bc0, pnb0, pdb0, o,
                          planes):
            continue
        k, end = nbr_start[i], nbr_start[i + 1]
        k0, end0 = start0[o], start0[o + 1]
        if fast and end - k == end0 - k0:
            # the whole list now is the old one, particle for particle (origin), and none of
            # them changed: its entries within 2h are the old ones, in order, bit for bit
            whole = True
            for t in range(end - k):
                j = nbr_idx[k + t]
                if j >= n_map or unchanged[j] == 0 or origin[j] != idx0[k0 + t]:
                    whole = False
                    break
            if whole:
                out[i] = 1
                count += 1
                continue
        same = True
        while True:
            j, k = _next_in_support(x, i, nbr_idx, k, end, r2max)
            j0, k0 = _next_in_support(x0, o, idx0, k0, end0, r2max)
            if j < 0 or j0 < 0:
                same = j < 0 and j0 < 0
                break
            if not _same_bits(xb, mb, rhob, bc, pnb, pdb, j, xb0, mb0, rhob0, bc0, pnb0, pdb0,
                              j0, planes):
                same = False
                break
        if same:
            out[i] = 1
            count += 1
    return count


@njit(cache=True, parallel=True)
def _unchanged(xb, mb, rhob, bc, pnb, pdb, xb0, mb0, rhob0, bc0, pnb0, pdb0, origin, planes,
               out):
    """out[j] = 1 where particle j holds the bits of its origin row in the reference."""
    for j in prange(origin.shape[0]):
        o = origin[j]
        out[j] = 1 if o >= 0 and _same_bits(xb, mb, rhob, bc, pnb, pdb, j, xb0, mb0, rhob0,
                                           bc0, pnb0, pdb0, o, planes) else 0


def same_support(now, ref, origin, ok, r2max, planes, out, whole_lists=True):
    """Rows whose conduction support is, bit for bit, the one a reference row had: out[i] = 1
    where ``o = origin[i] >= 0``, ``ok[o] != 0``, row i now and row o of the reference hold
    the same x, m, rho and heat_bc (and plane, where ``planes``), and so does every k-th
    entry within 2h of row i's neighbour list now and of row o's list then, in list order,
    with as many entries.  Every quantity of the geometry (surface plane, Laplacian
    normalisation, the rigid pairs) is a function of exactly these numbers in this order,
    so a row marked here would compute what row o holds (if row o held it for the reference).
    With ``whole_lists`` a row whose whole list (skin included) is its origin row's, entry
    for entry through ``origin``, and whose every entry holds its origin's bits
    (``_unchanged``) is marked without the walk: its entries within 2h are then the old ones
    in the old order (the same distances from the same bits), so the marks are the walk's.

    now, ref : (x (n, dim), m (n,), rho (n,), heat_bc (n,) int8, plane_n (n, dim),
    plane_d (n,), nbr_start, nbr_idx) of the current particles and of the reference (plane
    arrays may be empty unless ``planes``);  origin : (rows,) int64 — the reference row of
    each current row, -1: none;  ok : (n_ref,) int8 — reference rows whose quantity holds;
    r2max : (2h)^2;  out : (n,) int8.  Returns the count of marked rows."""
    x, m, rho, bc, pn, pd, start, idx = now
    x0, m0, rho0, bc0, pn0, pd0, start0, idx0 = ref
    bits = [np.ascontiguousarray(a).view(np.int64) for a in (x, m, rho, x0, m0, rho0)]
    if planes:
        pbits = [np.ascontiguousarray(a).view(np.int64) for a in (pn, pd, pn0, pd0)]
    else:
        e2, e1 = np.zeros((0, x.shape[1]), dtype=np.int64), np.zeros(0, dtype=np.int64)
        pbits = [e2, e1, e2, e1]
    unchanged = np.zeros(0, dtype=np.int8)
    if whole_lists:
        unchanged = np.empty(origin.shape[0], dtype=np.int8)
        _unchanged(bits[0], bits[1], bits[2], bc, pbits[0], pbits[1], bits[3], bits[4],
                   bits[5], bc0, pbits[2], pbits[3], origin, planes, unchanged)
    return _same_support(x, bits[0], bits[1], bits[2], bc, pbits[0], pbits[1], start, idx,
                         x0, bits[3], bits[4], bits[5], bc0, pbits[2], pbits[3], start0, idx0,
                         origin, ok, r2max, planes, out, unchanged)


@njit(cache=True, parallel=True)
def _carry_pairs(x, heat_bc, nbr_start, nbr_idx, carry, origin, r2max, write, pair_start,
                 mirror_start, pair_j, pair_F, pair_r2, pair_m, mirror_f, mirror_F, mirror_r2,
                 start0, F0, r20, m0, mf0, mF0, mr20):
    """Count (``write`` False) or write the pairs of the ``carry`` rows from the reference
    lists of their origin rows: j from the row's list now (its conducting entries within 2h,
    in order: those of the origin row, :func:`same_support`), the rest copied (a row's mirror
    terms are consecutive, in the order of its pairs)."""
    n = carry.shape[0]
    for i in prange(n):
        if carry[i] == 0:
            continue
        o = origin[i]
        if not write:
            pair_start[i + 1] = start0[o + 1] - start0[o]
            nm = 0
            for p0 in range(start0[o], start0[o + 1]):
                if m0[p0] >= 0:
                    nm += 1
            mirror_start[i + 1] = nm
            continue
        p = pair_start[i]
        p0 = start0[o]
        q = mirror_start[i]
        k, end = nbr_start[i], nbr_start[i + 1]
        while True:
            j, k = _next_in_support(x, i, nbr_idx, k, end, r2max)
            if j < 0:
                break
            if heat_bc[j] == HEAT_ADIABATIC:
                continue
            pair_j[p] = j
            pair_F[p] = F0[p0]
            pair_r2[p] = r20[p0]
            q0 = m0[p0]
            if q0 >= 0:
                pair_m[p] = q
                mirror_f[q] = mf0[q0]
                mirror_F[q] = mF0[q0]
                mirror_r2[q] = mr20[q0]
                q += 1
            else:
                pair_m[p] = -1
            p += 1
            p0 += 1


@njit(cache=True)
def follow_lagged(x, rho, lag_rows, tol_x, tol_rho, x_geo, rho_geo):
    """The lagged configuration of the conduction (module docstring): a row of ``lag_rows``
    takes its live x and rho into ``x_geo``, ``rho_geo`` when ``|x_i - x~_i| > tol_x`` or
    ``|rho_i - rho~_i| > tol_rho rho~_i``; every other row takes them at every call.  Returns
    the count of ``lag_rows`` rows that followed.

    x, x_geo : (n, dim) float64, m;  rho, rho_geo : (n,) float64, kg/m^3 (``x_geo``,
    ``rho_geo`` updated);  lag_rows : (n,) int8 — the elastic solid's rows;
    tol_x : float, m (tau dx);  tol_rho : float (tau_rho)."""
    n, dim = x.shape
    tol2 = tol_x * tol_x
    count = 0
    for i in range(n):
        if lag_rows[i] != 0:
            d2 = 0.0
            for d in range(dim):
                dd = x[i, d] - x_geo[i, d]
                d2 += dd * dd
            if d2 <= tol2 and abs(rho[i] - rho_geo[i]) <= tol_rho * rho_geo[i]:
                continue
            count += 1
        for d in range(dim):
            x_geo[i, d] = x[i, d]
        rho_geo[i] = rho[i]
    return count


@njit(cache=True, parallel=True)
def heat_rates_listed(x, m, rho, rho_geo, T, k, heat_bc, plane_n, plane_d, norm_c, nbr_start,
                      nbr_idx, h, kernel, w_norm, pair_use, pair_start, pair_j, pair_F, pair_r2,
                      pair_m, mirror_f, mirror_F, mirror_r2, out_dh, symmetric_mirror=False):
    """dh/dt by conduction of every free row: the conduction sum of
    :func:`sph_server.fluid.wcsph.fluid_rates` on its own (the same terms in the same order),
    the rows of ``pair_use`` from their listed pairs (:func:`rigid_pairs`), the others from
    the neighbour list; with ``rho_geo is rho`` it is that loop's ``out_dh`` bit for bit.

    x : (n, dim) float64, m — the positions the geometry is taken at (the lagged ones);
    m : (n,) kg;  rho : (n,) kg/m^3 — the densities of each pair's ``m_j / (rho_i rho_j)``;
    rho_geo : (n,) kg/m^3 — those of the geometry (the mirror weights' spacing);
    T : (n,) K;  k : (n,) W/(m K);  heat_bc : (n,) int8;  plane_n, plane_d, norm_c, the CSR
    list, h, kernel, w_norm, the pair lists: as ``fluid_rates``;  out_dh : (n,) W/kg.
    symmetric_mirror : the mirror terms of the rows from the list by
    :func:`~sph_server.heat.heat_conduction.mirror_pair_symmetric` (the same bits in both
    rows of a pair, so ``sum_i m_i dh_i = 0`` to round-off even where a mirror depth is zero
    in exact arithmetic; the listed pairs then from ``rigid_pairs(symmetric=True)``);
    False: by ``mirror_pair``, the melt loop's terms bit for bit."""
    n, dim = x.shape
    eta2_heat = HEAT_ETA2 * h * h
    r2max = support_radius2(h)
    mirror = plane_d.shape[0] > 0
    normalise = norm_c.shape[0] > 0
    cached = pair_use.shape[0] > 0
    for i in prange(n):
        out_dh[i] = 0.0
        if heat_bc[i] != HEAT_FREE:
            continue
        surf_i = mirror and plane_d[i] > 0.0
        c_i = norm_c[i] if normalise else 1.0
        rho_i = rho[i]
        dh = 0.0
        if cached and pair_use[i] != 0:
            out_dh[i] = listed_row_dh(i, m, rho, k, T, heat_bc, normalise, c_i, norm_c,
                                      pair_start, pair_j, pair_F, pair_r2, pair_m, mirror_f,
                                      mirror_F, mirror_r2, eta2_heat)
            continue
        for kk in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[kk]
            xij0 = x[i, 0] - x[j, 0]
            xij1 = x[i, 1] - x[j, 1]
            xij2 = x[i, 2] - x[j, 2] if dim == 3 else 0.0
            r2 = xij0 * xij0 + xij1 * xij1 + xij2 * xij2
            if r2 >= r2max or heat_bc[j] == HEAT_ADIABATIC:
                continue
            F = kernel_dw_over_r(r2 ** 0.5, h, w_norm, kernel)
            qh = heat_pair(m[j], rho_i, rho[j], k[i], k[j], T[i], T[j], F, r2, eta2_heat)
            if heat_bc[j] == HEAT_FREE:
                if surf_i or (mirror and plane_d[j] > 0.0):
                    if symmetric_mirror:
                        rm2, f = mirror_pair_symmetric(x, m, rho_geo, i, j, plane_n, plane_d,
                                                       r2, dim)
                    else:
                        rm2, f = mirror_pair(x, m, rho_geo, i, j, plane_n, plane_d, r2, dim)
                    if 0.0 < rm2 < r2max:
                        Fm = kernel_dw_over_r(rm2 ** 0.5, h, w_norm, kernel)
                        qh += f * heat_pair(m[j], rho_i, rho[j], k[i], k[j], T[i], T[j], Fm,
                                            rm2, eta2_heat)
                if normalise:
                    qh *= 0.5 * (c_i + norm_c[j])
            elif normalise:
                qh *= c_i
            dh += qh
        out_dh[i] = dh
