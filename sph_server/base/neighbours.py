"""Neighbour search: a cell-list builder (numba, parallel) and a brute-force reference.

The list is CSR (``docs/internals.md``): ``nbr_start : (n+1,) int64`` and
``nbr_idx : (nnz,) int32``; the neighbours of ``i`` are
``nbr_idx[nbr_start[i]:nbr_start[i+1]]`` — every ``j != i`` with
``|x_i - x_j| < radius``.  The solver builds the list with ``radius = 2h + skin`` and
reuses it while no two particles can have closed in by more than the skin since the build
(Verlet 1967): every pair within ``2h`` at a later step is then still in the list
(``[solver] neighbour_check``: the fastest particle's bound against half the skin, or
:func:`pair_closing_bound`, each particle's own displacement).

Cells have edge ``>= radius / 2``, so neighbours of a particle lie in the block of
``5^dim`` cells around its own.  The build is two passes over particles (count, fill), each
parallel over the destination ``i`` that writes only its own row, so the result is
deterministic and independent of the thread count.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

from sph_server.base.kernels import distance2


#: cells searched on each side of a particle's cell; the cell edge is radius / _REACH
_REACH = 2


@njit(cache=True)
def _cell_grid(x, radius, max_cells):
    """Grid origin (3,), cell edge and cells per axis (3,) int64 for positions x (n, dim)."""
    n, dim = x.shape
    lo = np.zeros(3)
    hi = np.zeros(3)
    for d in range(dim):
        lo[d] = x[0, d]
        hi[d] = x[0, d]
    for i in range(n):
        for d in range(dim):
            v = x[i, d]
            if v < lo[d]:
                lo[d] = v
            if v > hi[d]:
                hi[d] = v
    edge = radius
    ncell = np.ones(3, dtype=np.int64)
    while True:
        total = 1
        for d in range(dim):
            ncell[d] = int((hi[d] - lo[d]) / edge) + 1
            total *= ncell[d]
        if total <= max_cells:
            break
        # Sparse or huge domains: larger cells keep memory bounded and stay correct
        # (edge >= radius still holds).
        edge *= 1.5
    return lo, edge, ncell


@njit(cache=True)
def cell_keys(x, radius, max_cells, out_keys):
    """Linear cell index of every particle; returns (origin (3,), edge m, ncell (3,) int64).

    Parameters
    ----------
    x : (n, dim) float64, m.
    radius : float, m — search radius (cell edge lower bound).
    max_cells : int — upper bound on the number of cells.
    out_keys : (n,) int64 — written with the cell index (x fastest).
    """
    n, dim = x.shape
    lo, edge, ncell = _cell_grid(x, radius, max_cells)
    for i in range(n):
        key = 0
        stride = 1
        for d in range(dim):
            c = int((x[i, d] - lo[d]) / edge)
            if c >= ncell[d]:
                c = ncell[d] - 1
            key += c * stride
            stride *= ncell[d]
        out_keys[i] = key
    return lo, edge, ncell


@njit(cache=True)
def _bin_particles(keys, ncell_total, cell_start, cell_particles):
    """Counting sort of particles by cell: cell_start (ncell+1,), cell_particles (n,)."""
    n = keys.shape[0]
    cell_start[:] = 0
    for i in range(n):
        cell_start[keys[i] + 1] += 1
    for c in range(ncell_total):
        cell_start[c + 1] += cell_start[c]
    fill = cell_start[:-1].copy()
    for i in range(n):
        c = keys[i]
        cell_particles[fill[c]] = i
        fill[c] += 1


@njit(cache=True)
def _scan_row(i, x, r2max, lo, edge, ncell, reach, cell_start, cell_particles, out_idx, pos,
              write, cap):
    """Count (write=False) or write (write=True; at out_idx[pos:], not past out_idx[cap - 1])
    the neighbours of i; returns the count.

    The neighbours lie in the block of (2 reach + 1)^dim cells around i's cell (cell edge
    >= radius / reach).  Cell keys run x fastest, so the cells along x of each (y, z) row of
    the block are one contiguous range of ``cell_particles``.  No arrays are allocated here
    (this runs twice per particle per build, in parallel).
    """
    dim = x.shape[1]
    c0 = min(int((x[i, 0] - lo[0]) / edge), ncell[0] - 1)
    c1 = min(int((x[i, 1] - lo[1]) / edge), ncell[1] - 1)
    c2 = min(int((x[i, 2] - lo[2]) / edge), ncell[2] - 1) if dim == 3 else 0
    zlo = -reach if dim == 3 else 0
    zhi = reach if dim == 3 else 0
    xi0 = x[i, 0]
    xi1 = x[i, 1]
    xi2 = x[i, 2] if dim == 3 else 0.0
    cxa = max(c0 - reach, 0)
    cxb = min(c0 + reach, ncell[0] - 1)
    count = 0
    for dz in range(zlo, zhi + 1):
        cz = c2 + dz
        if cz < 0 or cz >= ncell[2]:
            continue
        for dy in range(-reach, reach + 1):
            cy = c1 + dy
            if cy < 0 or cy >= ncell[1]:
                continue
            base = ncell[0] * (cy + ncell[1] * cz)
            for k in range(cell_start[base + cxa], cell_start[base + cxb + 1]):
                j = cell_particles[k]
                if j == i:
                    continue
                d0 = xi0 - x[j, 0]
                d1 = xi1 - x[j, 1]
                r2 = d0 * d0 + d1 * d1
                if dim == 3:
                    d2 = xi2 - x[j, 2]
                    r2 += d2 * d2
                if r2 < r2max:
                    if write and pos + count < cap:
                        out_idx[pos + count] = j
                    count += 1
    return count


@njit(cache=True, parallel=True)
def _count_rows(x, r2max, lo, edge, ncell, reach, cell_start, cell_particles, counts):
    n = counts.shape[0]
    dummy = np.empty(0, dtype=np.int32)
    for i in prange(n):
        counts[i] = _scan_row(i, x, r2max, lo, edge, ncell, reach, cell_start, cell_particles,
                              dummy, 0, False, 0)


@njit(cache=True, parallel=True)
def _fill_rows(x, r2max, lo, edge, ncell, reach, cell_start, cell_particles, nbr_start,
               nbr_idx):
    n = nbr_start.shape[0] - 1
    cap = nbr_idx.shape[0]
    for i in prange(n):
        _scan_row(i, x, r2max, lo, edge, ncell, reach, cell_start, cell_particles,
                  nbr_idx, nbr_start[i], True, cap)


@njit(cache=True)
def _fill_serial(x, r2max, lo, edge, ncell, reach, cell_start, cell_particles, nbr_start,
                 nbr_idx, rows):
    """Count and write rows 0..rows-1 in one pass, one after another (one thread): the list
    of :func:`_count_rows` + :func:`_fill_rows`; returns its length, or -1 when it does not
    fit in nbr_idx (nothing past its end is written)."""
    cap = nbr_idx.shape[0]
    pos = 0
    for i in range(rows):
        nbr_start[i] = pos
        pos += _scan_row(i, x, r2max, lo, edge, ncell, reach, cell_start, cell_particles,
                         nbr_idx, pos, True, cap)
    nbr_start[rows] = pos
    return pos if pos <= cap else -1


def build_cell_list(x, radius, nbr_idx_buffer=None, n_rows=None):
    """Neighbour list of ``x`` within ``radius`` by a cell list.

    Parameters
    ----------
    x : (n, dim) float64, m — positions, dim 2 or 3, finite.
    radius : float, m — search radius (> 0); pairs with ``|x_i - x_j| < radius``.
    nbr_idx_buffer : (cap,) int32 or None — reused for ``nbr_idx`` when large enough
        (avoids reallocating every rebuild); the returned ``nbr_idx`` is a view of it.
    n_rows : int or None — only the first ``n_rows`` particles get neighbours (all ``n`` are
        searched as neighbours); the rows after them are empty. None: every row (``n``).
        Symmetry ghosts (``sph_server.base.symmetry``) are such source-only rows.

    Returns
    -------
    nbr_start : (n+1,) int64
    nbr_idx : (nnz,) int32 — within each row in cell order (deterministic).
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] not in (2, 3):
        raise ValueError(f"x must have shape (n, 2) or (n, 3), got {x.shape}")
    if not (radius > 0.0 and np.isfinite(radius)):
        raise ValueError(f"radius must be positive and finite, got {radius}")
    n = x.shape[0]
    nbr_start = np.zeros(n + 1, dtype=np.int64)
    if n == 0:
        return nbr_start, np.empty(0, dtype=np.int32)
    if not np.all(np.isfinite(x)):
        raise ValueError("x contains non-finite positions")
    rows = n if n_rows is None else int(n_rows)
    if not 0 <= rows <= n:
        raise ValueError(f"n_rows must be in [0, {n}], got {n_rows}")
    keys = np.empty(n, dtype=np.int64)
    # cells of half the radius, 5^dim of them searched: 42 % fewer candidate pairs than
    # cells of the radius (5^3/8 = 15.6 against 3^3 = 27 radius^3 of volume); with the
    # allocation-free row scan, a 27 000-particle lattice at radius 3.25 dx built in 0.32 s
    # instead of 0.90 s (one thread, same loaded machine; build time in benchmarks/sph_step.py)
    lo, edge, ncell = cell_keys(x, float(radius) / _REACH, 16 * n + 64, keys)
    ncell_total = int(ncell[0] * ncell[1] * ncell[2])
    cell_start = np.empty(ncell_total + 1, dtype=np.int64)
    cell_particles = np.empty(n, dtype=np.int64)
    _bin_particles(keys, ncell_total, cell_start, cell_particles)
    r2max = float(radius) ** 2
    if nbr_idx_buffer is not None and numba.get_num_threads() == 1:
        # one thread: one pass into the buffer (the rows of count + fill, half the distances)
        nnz = _fill_serial(x, r2max, lo, edge, ncell, _REACH, cell_start, cell_particles,
                           nbr_start, nbr_idx_buffer, rows)
        if nnz >= 0:
            nbr_start[rows + 1:] = nnz
            return nbr_start, nbr_idx_buffer[:nnz]
    counts = np.empty(rows, dtype=np.int64)
    _count_rows(x, r2max, lo, edge, ncell, _REACH, cell_start, cell_particles, counts)
    np.cumsum(counts, out=nbr_start[1:rows + 1])
    nbr_start[rows + 1:] = nbr_start[rows]
    nnz = int(nbr_start[-1])
    if nbr_idx_buffer is not None and nbr_idx_buffer.shape[0] >= nnz:
        nbr_idx = nbr_idx_buffer[:nnz]
    else:
        nbr_idx = np.empty(nnz, dtype=np.int32)
    _fill_rows(x, r2max, lo, edge, ncell, _REACH, cell_start, cell_particles,
               nbr_start[:rows + 1], nbr_idx)
    return nbr_start, nbr_idx


@njit(cache=True, parallel=True)
def rows_touching(mask, nbr_start, nbr_idx, out):
    """out[i] = 1 where row i or one of its neighbours is marked in ``mask``, else 0; returns
    the count of such rows.

    mask, out : (n,) int8;  nbr_start : (rows+1,) int64 (rows <= n; rows past it are empty);
    nbr_idx : (nnz,) int32."""
    n = out.shape[0]
    count = 0
    for i in prange(n):
        hit = mask[i]
        if hit == 0 and i + 1 < nbr_start.shape[0]:
            for kk in range(nbr_start[i], nbr_start[i + 1]):
                if mask[nbr_idx[kk]] != 0:
                    hit = 1
                    break
        out[i] = hit
        count += hit
    return count


def cell_order(x, radius):
    """Permutation (n,) int64 that sorts particles by cell index (x fastest), stable.

    Applied to the particle arrays before a build, it keeps the neighbours of a
    particle close in memory.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    n = x.shape[0]
    keys = np.empty(n, dtype=np.int64)
    if n:
        cell_keys(x, float(radius), 4 * n + 64, keys)
    return np.argsort(keys, kind="stable")


@njit(cache=True)
def _brute_rows(x, r2max, nbr_start, nbr_idx, write):
    """Count (write=False: nbr_start[i + 1] = count of row i) or write (write=True, rows
    from nbr_start) every pair closer than sqrt(r2max), by brute force."""
    n = x.shape[0]
    for i in range(n):
        p = nbr_start[i]
        c = 0
        for j in range(n):
            if j != i and distance2(x, i, x, j) < r2max:
                if write:
                    nbr_idx[p + c] = j
                c += 1
        if not write:
            nbr_start[i + 1] = c


def brute_force_neighbours(x, radius):
    """Reference O(n^2) neighbour list (same contract as :func:`build_cell_list`).

    Rows are in increasing ``j``.  For tests only.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    n = x.shape[0]
    r2max = float(radius) ** 2
    nbr_start = np.zeros(n + 1, dtype=np.int64)
    nbr_idx = np.empty(0, dtype=np.int32)
    _brute_rows(x, r2max, nbr_start, nbr_idx, False)
    np.cumsum(nbr_start, out=nbr_start)
    nbr_idx = np.empty(int(nbr_start[-1]), dtype=np.int32)
    _brute_rows(x, r2max, nbr_start, nbr_idx, True)
    return nbr_start, nbr_idx


# ---------------------------------------------------------------------- the list's validity
@njit(cache=True)
def pair_closing_bound(x, x_ref, v, a, moving, dt, planes, support, radius, far, offset, out_d):
    """The Verlet criterion on each particle's own displacement since the build.

    A list built with radius ``R = 2h + skin`` at positions ``x_ref`` holds every pair that
    is within ``2h`` at positions ``x`` as long as no pair outside it has closed in by more
    than the skin; a pair (i, j) closes in by at most ``d_i + d_j``, ``d_i = |x_i - x_ref,i|``
    (triangle inequality), so the list is valid while the two largest displacements sum to
    at most the skin (Allen & Tildesley, *Computer Simulation of Liquids*, 2nd ed. 2017,
    sect. 5.3.3; LAMMPS ``neigh_modify check yes`` builds when any particle moved more than
    half the skin, the same bound with ``d_2 = d_1``).  For a step of ``dt`` still to come
    each ``d_i`` is bounded by ``|x_i - x_ref,i| + s_i``, ``s_i = dt (|v_i| + dt/2 |a_i|)``
    on moving rows (the predictor ``x += dt v + dt^2/2 a`` moves a particle by at most that
    for every dt' <= dt, so a halved retry stays inside the bound); ``dt = 0`` gives the
    displacement now.  ``offset`` (m) is added to every ``d_i``: a bound on what the
    reference is known to lack (a resume from a checkpoint without ``x_ref``: the
    fastest-particle bound).

    Symmetry planes (``sph_server.base.symmetry``): an image of particle j moves as j, by
    d_j, so a pair of i with an image of another particle is bounded as (i, j).  A pair of i
    with its *own* image across the planes of a subset S is at distance ``2 rho_S,i``,
    ``rho_S,i = |x_i|`` over the axes of S; it is in the list if ``2 rho_S < R`` at the build
    (``2 (rho_S,ref + offset) < R`` is what is sure) and otherwise must keep ``2 (rho_S,i -
    s_i) >= 2h``, which is checked as such (the mirror distance is known exactly, not
    bounded by ``2 d_i``).

    A particle whose row was empty at the build (``far[i] >= 0``: no particle of the full
    mirrored body within R) comes within 2h of no particle j while ``d_i + max_j d_j <=
    far[i] = D_i - 2h``, D_i its distance to the nearest other particle (images of itself
    included) at the build (:func:`isolated_reach`): every pair (i, j) is then safe
    whatever j, and i is left out of the two largest.  Where that fails it is counted as
    any other row (its pairs were at least R apart).  Spatter flying away from the melt
    then stops setting the builds once its gap exceeds its flight.

    Parameters
    ----------
    x, v, a : (>= n, dim) float64 — positions (m), velocities (m/s), accelerations (m/s^2);
        only the first n rows (the real ones) are read.
    x_ref : (n, dim) float64, m — positions at the build.
    moving : (>= n,) int8 — rows the predictor moves.
    dt : float, s — the step to come (0: none).
    planes : (k,) int64 — axes of the symmetry planes (k = 0, 1 or 2).
    support, radius : float, m — 2h and the list's radius R.
    far : (n,) float64, m — ``D_i - 2h`` for rows empty at the build, -1 for the others.
    offset : float, m.
    out_d : (n,) float64 — scratch, written with each row's bound d_i.

    Returns
    -------
    d_1 + d_2 : float, m — the two largest d_i of the rows not held to their own gap, or
    +inf where a particle may come within 2h of an own image not in the list. The list
    holds for the step while it is <= skin.
    """
    n, dim = x_ref.shape
    k = planes.shape[0]
    m_all = 0.0
    n_far = 0
    own = False
    half = 0.5 * support
    for i in range(n):
        s = 0.0
        for d in range(dim):
            dd = x[i, d] - x_ref[i, d]
            s += dd * dd
        step = 0.0
        if moving[i]:
            sv = 0.0
            sa = 0.0
            for d in range(dim):
                sv += v[i, d] * v[i, d]
                sa += a[i, d] * a[i, d]
            step = dt * (sv ** 0.5 + 0.5 * dt * sa ** 0.5)
        di = s ** 0.5 + offset + step
        out_d[i] = di
        if di > m_all:
            m_all = di
        if far[i] >= 0.0:
            n_far += 1
        # own images: across each plane, and across both (the corner image)
        for sub in range(1, 1 << k):
            r2 = 0.0
            r2_ref = 0.0
            for b in range(k):
                if sub & (1 << b):
                    ax = planes[b]
                    r2 += x[i, ax] * x[i, ax]
                    r2_ref += x_ref[i, ax] * x_ref[i, ax]
            if 2.0 * (r2_ref ** 0.5 + offset) >= radius and r2 ** 0.5 - step < half:
                own = True
    if own:
        return np.inf
    m1 = 0.0
    m2 = 0.0
    for i in range(n):
        di = out_d[i]
        if n_far and far[i] >= 0.0 and di + m_all <= far[i]:
            continue
        if di > m1:
            m2 = m1
            m1 = di
        elif di > m2:
            m2 = di
    return m1 + m2


@njit(cache=True)
def isolated_reach(x_full, rows, n, support, out_far):
    """``out_far[i] = D_i - support`` for the rows ``rows`` (empty at the build), by brute
    force over the full body: D_i is the distance from ``x_full[i]`` to the nearest point
    of ``x_full`` other than itself (``x_full``: the n real rows, then their mirror images
    image by image, ``sph_server.base.symmetry.full_body_images``; its own images count).

    x_full : (M n, dim) float64, m; rows : (k,) int64; support : float, m (2h);
    out_far : (n,) float64, written at ``rows``."""
    m, dim = x_full.shape
    for r in range(rows.shape[0]):
        i = rows[r]
        best = np.inf
        for k in range(m):
            if k == i:
                continue
            s = 0.0
            for d in range(dim):
                dd = x_full[k, d] - x_full[i, d]
                s += dd * dd
            if s < best:
                best = s
        out_far[i] = best ** 0.5 - support
