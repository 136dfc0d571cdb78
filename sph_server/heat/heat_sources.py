"""Absorbed laser intensity per triangle → heat source per particle (paper §4.1, eqs. 8–10).

For every triangle ``s`` of the surface mesh whose absorbed intensity ``I_s`` (W/m²) is at
or above the threshold (default 100 W/m², [Hu16] §4), a heat-source particle is put at the
triangle's centroid with radius

    r_s = sqrt(A_s / π),   A_s = ½ |a × b|                         (eq. 8)

Every receiving SPH particle ``j`` with ``|x_j − c_s| < 2 r_s`` gets the specific power

    q_j += (1/ρ_j) · I_s A_s / ζ_s   [W/kg],   ζ_s = Σ_j m_j/ρ_j = Σ_j V_j     (eqs. 9, 10)

so that Σ_j m_j q_j = Σ_s I_s A_s over the kept sources exactly (up to rounding): the watts
the ray tracer absorbed are the watts the particles receive.

Booking, never silent loss
--------------------------
* A kept triangle with **no receiving particle within its reach** cannot deposit: its power
  ``I_s A_s`` is returned as ``lost_W`` (the energy book adds it to the residual's terms).
* **Reach.** The paper's reach 2 r_s assumes triangles whose vertices are surface particles
  (Delaunay): the centroid then lies ~0.6 dx from its vertices and 2 r_s ≈ 0.8 dx reaches
  them. A marching-cubes mesh lies ~dx/2 *outside* the outer particle centres and its
  triangles are smaller than dx, so 2 r_s reaches nobody; ``min_reach`` (m) sets a lower
  bound of the reach, ``reach_s = max(2 r_s, min_reach)`` — use about 1.5 dx–2 dx there.
  ``min_reach = 0`` is the paper's rule exactly.
* Triangles below the threshold (and zero-area triangles, which carry no power) are
  skipped and counted; their power (≤ threshold × area) is reported as ``below_threshold_W``.
* Only particles with ``can_receive`` set take part (not walls, not deleted ones).

The distance test is strict (``<``, as the paper's "less than 2 r_s").

Following the beam (this project's addition, ``follow=``)
----------------------------------------------------------
The paper fixes the sources for a whole exchange interval. When the matter in a source's
reach is gone before the interval ends (evaporated, or pushed aside by the recoil pressure),
the paper's source heats nobody, while in the weld the rays absorbed there go on along
their path to the new surface behind it. With ``follow = d`` (unit beam direction) a kept
source with no receiver in reach is moved along d to the first matter in its path: among
the receivers whose distance from the line ``c_s + s d`` is below ``reach_s`` and that lie
downstream (``s > 0``), the nearest one fixes ``s*``; the source then deposits, by eqs.
9–10 and the same reach, around ``c_s + s* d`` — so it always touches that particle. A
source with no matter downstream (the beam went through the plate) stays lost. The rays'
own direction after reflections is not known to the SPH side; the beam axis is the
approximation (exact for the first hit of a vertical beam on the keyhole floor).

Which rule (``coupling.source_follow``): following the beam is the default; the paper's fixed
sources (``follow=None``, ``source_follow = "none"``) are retired as a modelling choice and
kept only for the paper-literal scenes and the studies that undo keyhole's departures. With
fixed 0.1 ms exchanges they deepen the keyhole by one particle layer per exchange (dx /
interval, a property of the scheme); with exchanges at the surface's pace
(``exchange_trigger_dx = 0.5``) the quarter spot weld with fixed sources ends 7 % (0.5 ms) and
11 % (1.0 ms) below the deepest-surface band of following sources and reaches 500 µm 38 µs
later, one run to 1.0 ms: not shown to converge to the same limit (docs/results.md,
"Exchanges at the surface's pace").

The vertex deposit (``coupling.deposit = "vertices"``, :func:`deposit_vertices`)
-------------------------------------------------------------------------------------
On the Delaunay mesh, whose vertices are surface particles, a kept triangle s with vertex
particles (a, b, c) hands its absorbed power to them, one third each:

    m_a q_a += P_s / 3,   P_s = I_s A_s,   likewise b and c,

the lumped (nodal) load of a uniform flux on a linear (3-node) surface element: the
consistent load ∫_s I N_a dA of a constant flux with the linear shape function N_a is
I_s A_s / 3 (every N_a integrates to A_s/3), and lumping puts it on the node ([Zie05]
O. C. Zienkiewicz, R. L. Taylor, J. Z. Zhu, *The Finite Element Method: Its Basis and
Fundamentals*, 6th ed., §3.2 and ch. 16 on mass/load lumping). Equivalently: the power
absorbed on a surface element goes to the particles that carry it, by the barycentric
weight (1/3) of its centroid. It is local (no reach, no dependence on dx beyond the mesh
itself) and conserves power exactly per triangle. Vertex particles that are gone (deleted,
or not receiving: walls) give their share to the triangle's remaining vertex particles,
equally; a triangle with none left follows the beam as the sources do (``follow``: its whole
power goes to the first receiving particle downstream within its reach, a point load) or,
without ``follow``, is booked lost.

In 2D scenes (x in the (x, z) plane, mass per unit depth) the caller maps the extruded
strip to the plane and converts watts to watts per metre of depth before calling; this
module only needs centroids in the same dimension as the particles.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

__all__ = ["DEFAULT_THRESHOLD_W_M2", "DepositResult", "triangle_centroids_areas", "deposit",
           "accumulate_sources", "deposit_vertices", "accumulate_vertices"]

#: Intensity threshold below which a triangle is no heat source, W/m² ([Hu16] §4).
DEFAULT_THRESHOLD_W_M2 = 100.0


class DepositResult(NamedTuple):
    """Power book of one call of :func:`deposit` (all in W)."""

    deposited_W: float        #: Σ_j m_j q_j, equals Σ I_s A_s of the sources that reached particles
    lost_W: float             #: Σ I_s A_s of kept triangles with no receiving particle in reach
    below_threshold_W: float  #: Σ I_s A_s of the skipped triangles (I_s < threshold or A_s = 0)
    n_kept: int               #: triangles at or above the threshold with A_s > 0
    n_skipped: int            #: triangles below the threshold or of zero area
    n_unreached: int          #: kept triangles that found no receiver (their power is lost_W)
    n_followed: int = 0       #: sources moved along ``follow`` to the first matter downstream
    followed_W: float = 0.0   #: Σ I_s A_s of those sources (deposited, part of deposited_W)
    follow_distance_m: float = 0.0  #: largest distance a source moved along ``follow``


def triangle_centroids_areas(triangles):
    """Centroids and areas of triangles (eq. 8's A_s = ½ |a × b|).

    Parameters
    ----------
    triangles : (m, 3, 3) float64, m

    Returns
    -------
    centroids : (m, 3) float64, m
    areas : (m,) float64, m²
    """
    tri = np.asarray(triangles, dtype=np.float64)
    if tri.ndim != 3 or tri.shape[1:] != (3, 3):
        raise ValueError(f"triangles must have shape (m, 3, 3), got {tri.shape}")
    a = tri[:, 1] - tri[:, 0]
    b = tri[:, 2] - tri[:, 0]
    return tri.mean(axis=1), 0.5 * np.linalg.norm(np.cross(a, b), axis=1)


@njit(cache=True)
def accumulate_sources(pair_src, pair_dst, power_s, m, rho, out_zeta, out_q):
    """Eqs. 9–10 over (source, particle) pairs: ζ_s, then q_j = Σ_s P_s / (ρ_j ζ_s).

    Parameters
    ----------
    pair_src : (k,) int64
        Source index of each pair.
    pair_dst : (k,) int64
        Receiving particle index of each pair.
    power_s : (n_src,) float64, W
        I_s A_s of each source.
    m : (n,) float64, kg
    rho : (n,) float64, kg/m³
    out_zeta : (n_src,) float64, m³, output
        ζ_s = Σ_j m_j/ρ_j over the pairs of s; zero for sources without pairs.
    out_q : (n,) float64, W/kg, output
        Overwritten with the deposited specific power.
    """
    for s in range(out_zeta.shape[0]):
        out_zeta[s] = 0.0
    for j in range(out_q.shape[0]):
        out_q[j] = 0.0
    for k in range(pair_src.shape[0]):
        j = pair_dst[k]
        out_zeta[pair_src[k]] += m[j] / rho[j]
    for k in range(pair_src.shape[0]):
        s = pair_src[k]
        j = pair_dst[k]
        out_q[j] += power_s[s] / (rho[j] * out_zeta[s])


def _lateral_basis(d):
    """Orthonormal rows spanning the plane (line in 2D) normal to the unit vector d."""
    if d.shape[0] == 2:
        return np.array([[-d[1], d[0]]])
    e = np.zeros(3)
    e[np.argmin(np.abs(d))] = 1.0
    u = np.cross(d, e)
    u /= np.linalg.norm(u)
    return np.array([u, np.cross(d, u)])


def _follow(centres, reach, d, x_recv):
    """First matter along d for each centre: (index into x_recv or -1, distance s* ≥ 0).

    A receiver j is in the path of centre c when its distance from the line c + s d is
    below the reach and s = (x_j − c)·d > 0; the one with the smallest s is hit first.

    Only the receivers whose lateral coordinates lie in the centres' lateral box widened by
    the largest reach (and a margin of 1e-9 of it) go into the search tree: a point outside
    it is farther than the reach from every centre along one lateral axis already, so the
    candidates of each centre are the same set as with every receiver in the tree (the
    tree's distance test reads only the point's own coordinates, whatever the tree), and
    s* = min s over them the same number. Where two candidates have the same s the index
    returned may be the other one's (the callers use only the distance and ``index >= 0``).
    """
    U = _lateral_basis(d)
    lat = x_recv @ U.T
    along = x_recv @ d
    hit = np.full(centres.shape[0], -1, dtype=np.int64)
    dist = np.zeros(centres.shape[0])
    if x_recv.shape[0] == 0 or centres.shape[0] == 0:
        return hit, dist
    c_lat = centres @ U.T
    pad = float(np.max(reach)) * (1.0 + 1e-9)
    lo, hi = c_lat.min(axis=0) - pad, c_lat.max(axis=0) + pad
    near = np.flatnonzero(np.all((lat >= lo) & (lat <= hi), axis=1))
    if near.size == 0:
        return hit, dist
    lists = cKDTree(lat[near]).query_ball_point(c_lat, reach, return_sorted=False)
    a_c = centres @ d
    for k, lst in enumerate(lists):
        if not lst:
            continue
        cand = near[np.asarray(lst, dtype=np.int64)]
        s = along[cand] - a_c[k]
        ok = s > 0.0
        if ok.any():
            i = np.argmin(np.where(ok, s, np.inf))
            hit[k], dist[k] = cand[i], s[i]
    return hit, dist


def deposit(centroids, areas, intensity, x, m, rho, can_receive, out_q, *,
            threshold=DEFAULT_THRESHOLD_W_M2, min_reach=0.0, follow=None):
    """Turn per-triangle absorbed intensity into W/kg per particle (eqs. 8–10 of [Hu16]).

    Parameters
    ----------
    centroids : (n_tri, dim) float64, m
        Triangle centroids (:func:`triangle_centroids_areas`), same dim as ``x``.
    areas : (n_tri,) float64, m²
    intensity : (n_tri,) float64, W/m², absorbed intensity from the ray tracer.
    x : (n, dim) float64, m
    m : (n,) float64, kg
    rho : (n,) float64, kg/m³
    can_receive : (n,) bool
        True for particles that may take up laser power (not walls, not deleted).
    out_q : (n,) float64, W/kg, output
        Overwritten: 0 for particles outside every source's reach.
    threshold : float, W/m²
        Triangles with I_s < threshold are skipped (default 100 W/m²).
    min_reach : float, m
        Lower bound of the reach radius (module docstring); 0 = the paper's 2 r_s.
    follow : (dim,) float64 or None
        Beam direction: a source with no receiver in reach moves along it to the first
        matter downstream (module docstring). None = the paper's rule (it is lost).

    Returns
    -------
    DepositResult
    """
    centroids = np.ascontiguousarray(centroids, dtype=np.float64)
    areas = np.asarray(areas, dtype=np.float64)
    intensity = np.asarray(intensity, dtype=np.float64)
    x = np.ascontiguousarray(x, dtype=np.float64)
    m = np.asarray(m, dtype=np.float64)
    rho = np.asarray(rho, dtype=np.float64)
    can_receive = np.asarray(can_receive)
    n_tri = areas.shape[0]
    n = x.shape[0]
    if x.ndim != 2 or centroids.ndim != 2 or centroids.shape != (n_tri, x.shape[1]):
        raise ValueError(f"centroids must have shape (n_tri, dim) = ({n_tri}, "
                         f"{x.shape[1] if x.ndim == 2 else '?'}) like x, got {centroids.shape}")
    if intensity.shape != (n_tri,):
        raise ValueError(f"intensity must have shape ({n_tri},), got {intensity.shape}")
    for name, arr in (("m", m), ("rho", rho), ("out_q", out_q)):
        if np.shape(arr) != (n,):
            raise ValueError(f"{name} must have shape ({n},), got {np.shape(arr)}")
    if not (isinstance(out_q, np.ndarray) and out_q.dtype == np.float64):
        raise ValueError("out_q must be a float64 numpy array")
    if can_receive.shape != (n,) or can_receive.dtype != np.bool_:
        raise ValueError(f"can_receive must be a ({n},) bool array")
    if not (np.all(np.isfinite(intensity)) and np.all(np.isfinite(areas))
            and np.all(np.isfinite(centroids))):
        raise ValueError("intensity, areas and centroids must be finite")
    if np.any(areas < 0):
        raise ValueError("areas must be >= 0")
    if not (np.isfinite(threshold) and threshold >= 0):
        raise ValueError(f"threshold must be a finite intensity >= 0 W/m², got {threshold}")
    if not (np.isfinite(min_reach) and min_reach >= 0):
        raise ValueError(f"min_reach must be a finite length >= 0 m, got {min_reach}")
    if follow is not None:
        follow = np.asarray(follow, dtype=np.float64)
        norm = float(np.linalg.norm(follow)) if follow.shape == (x.shape[1],) else 0.0
        if not (math.isfinite(norm) and norm > 0):
            raise ValueError(f"follow must be a finite nonzero ({x.shape[1]},) direction, got {follow}")
        follow = follow / norm
    recv = np.flatnonzero(can_receive)
    if not (np.all(m[recv] > 0) and np.all(rho[recv] > 0)
            and np.all(np.isfinite(m[recv])) and np.all(np.isfinite(rho[recv]))):
        ok = (m[recv] > 0) & (rho[recv] > 0) & np.isfinite(m[recv]) & np.isfinite(rho[recv])
        bad = recv[~ok][:3]
        raise ValueError(f"m and rho of receiving particles must be positive and finite: "
                         f"{int(np.count_nonzero(~ok))} are not, e.g. rows {bad.tolist()} with "
                         f"m = {m[bad].tolist()} kg, rho = {rho[bad].tolist()} kg/m^3")

    power = intensity * areas
    kept = (intensity >= threshold) & (areas > 0)
    below_W = float(power[~kept].sum())
    src = np.flatnonzero(kept)
    reach = np.maximum(2.0 * np.sqrt(areas[src] / np.pi), min_reach)
    reach = np.nextafter(reach, 0.0)  # cKDTree tests <=; the paper says "less than"

    if recv.size and src.size:
        # only particles within the sources' box take part (the trees stay small); along a
        # follow direction the box is open, the first matter may lie anywhere downstream
        r_max = float(reach.max())
        lo = centroids[src].min(axis=0) - r_max
        hi = centroids[src].max(axis=0) + r_max
        if follow is not None:
            open_ax = np.abs(follow) > 1e-12
            lo[open_ax], hi[open_ax] = -np.inf, np.inf
        recv = recv[np.all((x[recv] > lo) & (x[recv] < hi), axis=1)]
    tree = None
    if recv.size and src.size:
        tree = cKDTree(x[recv])  # the followed sources search the same tree again below
        lists = tree.query_ball_point(centroids[src], reach, return_sorted=False)
        counts = np.fromiter((len(lst) for lst in lists), dtype=np.int64, count=src.size)
        dst = recv[np.concatenate([np.asarray(lst, dtype=np.int64) for lst in lists])]
    else:
        counts = np.zeros(src.size, dtype=np.int64)
        dst = np.zeros(0, dtype=np.int64)
    pair_src = np.repeat(np.arange(src.size, dtype=np.int64), counts)
    reached = counts > 0
    followed = np.zeros(src.size, dtype=np.bool_)
    max_dist = 0.0
    if follow is not None and recv.size and not reached.all():
        lone = np.flatnonzero(~reached)
        hit, dist = _follow(centroids[src[lone]], reach[lone], follow, x[recv])
        ok = hit >= 0
        if ok.any():
            lone, dist = lone[ok], dist[ok]
            moved = centroids[src[lone]] + dist[:, None] * follow
            if tree is None:
                tree = cKDTree(x[recv])
            more = tree.query_ball_point(moved, reach[lone], return_sorted=False)
            n_more = np.fromiter((len(lst) for lst in more), dtype=np.int64, count=lone.size)
            pair_src = np.concatenate([pair_src, np.repeat(lone, n_more)])
            dst = np.concatenate([dst, recv[np.concatenate([np.asarray(lst, dtype=np.int64)
                                                            for lst in more])]])
            followed[lone] = n_more > 0
            reached |= followed
            max_dist = float(dist.max())
    zeta = np.empty(src.size)
    accumulate_sources(pair_src, dst.astype(np.int64), power[src], m, rho, zeta, out_q)

    return DepositResult(
        deposited_W=float(np.dot(m, out_q)),
        lost_W=float(power[src[~reached]].sum()),
        below_threshold_W=below_W,
        n_kept=int(src.size),
        n_skipped=int(n_tri - src.size),
        n_unreached=int(np.count_nonzero(~reached)),
        n_followed=int(np.count_nonzero(followed)),
        followed_W=float(power[src[followed]].sum()),
        follow_distance_m=max_dist,
    )


@njit(cache=True)
def accumulate_vertices(vertex_rows, live, power_s, out_W):
    """The vertex deposit's watts: each triangle's P_s shared equally by its live vertices.

    Parameters
    ----------
    vertex_rows : (k, 3) int64
        Receiving particle of each vertex of the k kept triangles.
    live : (k, 3) bool
        The vertex can take its share (a triangle's dead vertices give theirs to the others).
    power_s : (k,) float64, W
        I_s A_s of each triangle.
    out_W : (n,) float64, W, output
        Incremented by the shares (not cleared: the caller adds the followed triangles).

    Returns
    -------
    n_none : int — triangles with no live vertex (nothing added for them).
    """
    n_none = 0
    for s in range(vertex_rows.shape[0]):
        k = 0
        for a in range(3):
            if live[s, a]:
                k += 1
        if k == 0:
            n_none += 1
            continue
        share = power_s[s] / k
        for a in range(3):
            if live[s, a]:
                out_W[vertex_rows[s, a]] += share
    return n_none


def deposit_vertices(vertex_rows, centroids, areas, intensity, x, m, can_receive, out_q, *,
                     threshold=DEFAULT_THRESHOLD_W_M2, min_reach=0.0, follow=None):
    """The vertex deposit (module docstring): P_s / 3 to each vertex particle of triangle s.

    Parameters
    ----------
    vertex_rows : (n_tri, 3) int64
        Row in ``x`` of each triangle vertex's particle; -1 for a particle that is gone.
    centroids : (n_tri, dim) float64, m — only for the triangles with no vertex left.
    areas : (n_tri,) float64, m²
    intensity : (n_tri,) float64, W/m², absorbed intensity from the ray tracer.
    x : (n, dim) float64, m
    m : (n,) float64, kg
    can_receive : (n,) bool
    out_q : (n,) float64, W/kg, output — overwritten, q_j = (Σ shares of j) / m_j.
    threshold : float, W/m² — triangles with I_s < threshold are skipped.
    min_reach : float, m — reach of the beam-following search, max(2 r_s, min_reach).
    follow : (dim,) float64 or None — beam direction for triangles with no vertex left.

    Returns
    -------
    DepositResult (``n_unreached``: kept triangles whose power is lost; ``n_followed``:
    triangles with no vertex left that went to the first matter downstream).
    """
    vertex_rows = np.asarray(vertex_rows, dtype=np.int64)
    centroids = np.ascontiguousarray(centroids, dtype=np.float64)
    areas = np.asarray(areas, dtype=np.float64)
    intensity = np.asarray(intensity, dtype=np.float64)
    x = np.ascontiguousarray(x, dtype=np.float64)
    m = np.asarray(m, dtype=np.float64)
    can_receive = np.asarray(can_receive)
    n_tri = areas.shape[0]
    n = x.shape[0]
    if vertex_rows.shape != (n_tri, 3):
        raise ValueError(f"vertex_rows must have shape ({n_tri}, 3), got {vertex_rows.shape}")
    if np.any(vertex_rows >= n) or np.any(vertex_rows < -1):
        raise ValueError(f"vertex_rows must be rows of x (0..{n - 1}) or -1")
    if intensity.shape != (n_tri,) or centroids.shape != (n_tri, x.shape[1]):
        raise ValueError(f"intensity ({n_tri},) and centroids ({n_tri}, dim) expected, got "
                         f"{intensity.shape}, {centroids.shape}")
    if np.shape(m) != (n,) or np.shape(out_q) != (n,) or can_receive.shape != (n,):
        raise ValueError(f"m, out_q and can_receive must have shape ({n},)")
    if not (isinstance(out_q, np.ndarray) and out_q.dtype == np.float64):
        raise ValueError("out_q must be a float64 numpy array")
    if can_receive.dtype != np.bool_:
        raise ValueError("can_receive must be a bool array")
    if not (np.all(np.isfinite(intensity)) and np.all(np.isfinite(areas))):
        raise ValueError("intensity and areas must be finite")
    if np.any(areas < 0):
        raise ValueError("areas must be >= 0")
    if follow is not None:
        follow = np.asarray(follow, dtype=np.float64)
        norm = float(np.linalg.norm(follow)) if follow.shape == (x.shape[1],) else 0.0
        if not (math.isfinite(norm) and norm > 0):
            raise ValueError(f"follow must be a finite nonzero ({x.shape[1]},) direction, got {follow}")
        follow = follow / norm

    power = intensity * areas
    kept = (intensity >= threshold) & (areas > 0)
    below_W = float(power[~kept].sum())
    src = np.flatnonzero(kept)
    rows = vertex_rows[src]
    live = rows >= 0
    live[live] = can_receive[rows[live]]
    if np.any(live):
        r_live = rows[live]
        if not (np.all(m[r_live] > 0) and np.all(np.isfinite(m[r_live]))):
            raise ValueError("m of receiving vertex particles must be positive and finite")
    W = np.zeros(n)
    accumulate_vertices(np.where(live, rows, 0), live, power[src], W)
    none = np.flatnonzero(~live.any(axis=1))
    reached = np.ones(src.size, dtype=np.bool_)
    reached[none] = False
    followed = np.zeros(src.size, dtype=np.bool_)
    max_dist = 0.0
    recv = np.flatnonzero(can_receive)
    if none.size and follow is not None and recv.size:
        reach = np.maximum(2.0 * np.sqrt(areas[src[none]] / np.pi), min_reach)
        reach = np.nextafter(reach, 0.0)
        hit, dist = _follow(centroids[src[none]], reach, follow, x[recv])
        ok = hit >= 0
        np.add.at(W, recv[hit[ok]], power[src[none[ok]]])
        followed[none[ok]] = True
        reached[none[ok]] = True
        if ok.any():
            max_dist = float(dist[ok].max())
    out_q[:] = 0.0
    has = W != 0.0
    out_q[has] = W[has] / m[has]
    return DepositResult(
        deposited_W=float(np.dot(m, out_q)),
        lost_W=float(power[src[~reached]].sum()),
        below_threshold_W=below_W,
        n_kept=int(src.size),
        n_skipped=int(n_tri - src.size),
        n_unreached=int(np.count_nonzero(~reached)),
        n_followed=int(np.count_nonzero(followed)),
        followed_W=float(power[src[followed]].sum()),
        follow_distance_m=max_dist,
    )
