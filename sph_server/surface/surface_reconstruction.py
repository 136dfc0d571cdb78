"""Triangle meshes of the melt surface for the ray tracer (paper §4.3), two methods by name.

``"delaunay"`` — the paper's method ([Hu16] §4.3)
    2D Delaunay triangulation (scipy.spatial.Delaunay, Qhull) of the detected surface
    particles' (x, y), the vertices then lifted to their z. Per-triangle value = mean of the
    three vertex values (the paper's per-triangle temperature). Right for craters that are a
    graph z(x, y); it *cannot* represent an undercut (a keyhole wider below than at its
    mouth): points under an overhang share (x, y) with points above and the lifted
    triangulation folds over itself or hides the bulb. Our choice where several surface
    particles share exactly the same (x, y) (stair steps of a lattice): the highest one is
    kept, the one the beam sees first.

``"marching_cubes"`` — a 3D reconstruction that keeps undercuts (our addition)
    The SPH colour function of the material particles

        c(x) = Σ_j V_j W(x − x_j, h),   V_j = m_j / ρ_j                       (1)

    (the solver's kernel, ``[solver] kernel`` from ``sph_server.base.kernels``, support 2h) is
    sampled on a regular grid of spacing ≈ dx/2 inside a region-of-interest box around the beam, and its
    level set c = 0.5 is extracted by marching cubes (skimage.measure.marching_cubes,
    Lewiner). Inside the material c ≈ 1, outside c = 0, and for a half-space c = ½ exactly
    on its boundary, so the level ½ is the boundary of the particles' volume (dx/2 beyond
    the outer particle centres on a lattice). Per-triangle value = Shepard (kernel-weighted)
    interpolation of the particle values at the triangle centroid,

        T_s = Σ_j V_j T_j W(c_s − x_j, h) / Σ_j V_j W(c_s − x_j, h).            (2)

    Why this method: it is correct for any topology — undercuts, closed bubbles, droplets —
    with no parameter but h and the grid spacing, needs neither surface detection nor
    normals (unlike ball pivoting), has no radius to tune that opens holes on irregular
    particles (unlike alpha shapes), gives triangles of controlled size, orients them
    consistently (normals out of the material), and costs O(N) with a numba scatter. Its
    price: it smooths features smaller than ~h (sharp rims are rounded, a neck narrower than
    ~2h closes), and its vertices are not particles, so the heat-source reach must be
    widened (``heat_sources.deposit(min_reach=...)``), and the Shepard value (2) at a
    surface point is biased towards the interior particles by about |∇T|·dx.

A scene with a laser is 3D (``sph_server.base.scene``), so there is no 2D reconstruction.

Reference: [Hu16] §4.3; Lewiner et al., J. Graphics Tools 8 (2003) for marching cubes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy.spatial import Delaunay, cKDTree

from sph_server.base.kernels import CUBIC_SPLINE, kernel_sigma, kernel_w

__all__ = [
    "reconstruct_delaunay",
    "reconstruct_marching_cubes",
    "colour_on_grid",
    "shepard_at_points",
]


@njit(cache=True)
def _kernel_values(r, h, w_norm, kernel, out):
    """out[k] = W(r[k], h) [1/m^dim] (``sph_server.base.kernels.kernel_w``)."""
    for k in range(r.shape[0]):
        out[k] = kernel_w(r[k], h, w_norm, kernel)


@njit(cache=True)
def colour_on_grid(x, volume, h, origin, spacing, grid_shape, out_c, kernel=CUBIC_SPLINE):
    """Colour function (1), c = Σ_j V_j W(x − x_j, h), on a regular grid (scatter per particle).

    Parameters
    ----------
    x : (n, dim) float64, m
        Particle positions, dim 2 or 3.
    volume : (n,) float64, m^dim
        V_j = m_j / ρ_j.
    h : float, m
        Smoothing length; the kernel support is 2h.
    origin : (dim,) float64, m
        Position of grid node (0, 0[, 0]).
    spacing : float, m
        Grid spacing.
    grid_shape : (dim,) int64
        Number of nodes per axis.
    out_c : (prod(grid_shape),) float64, output (-)
        Overwritten with c at the nodes origin + index·spacing, C order (last axis fastest).
        Serial: the scatter writes of different particles overlap.
    kernel : int
        Kernel code (``sph_server.base.kernels``; the solver's ``sim.kernel``).
    """
    dim = x.shape[1]
    w_norm = kernel_sigma(h, dim, kernel)
    out_c[:] = 0.0
    rs = 2.0 * h
    lo = np.zeros(3, dtype=np.int64)
    hi = np.zeros(3, dtype=np.int64)
    shp = np.ones(3, dtype=np.int64)
    org = np.zeros(3)
    p = np.zeros(3)
    for d in range(dim):
        shp[d] = grid_shape[d]
        org[d] = origin[d]
    for j in range(x.shape[0]):
        skip = False
        for d in range(dim):
            p[d] = x[j, d]
            lo[d] = max(0, int(math.ceil((x[j, d] - rs - origin[d]) / spacing)))
            hi[d] = min(grid_shape[d] - 1, int(math.floor((x[j, d] + rs - origin[d]) / spacing)))
            if lo[d] > hi[d]:
                skip = True
        if skip:
            continue
        for a in range(lo[0], hi[0] + 1):
            da = org[0] + a * spacing - p[0]
            for b in range(lo[1], hi[1] + 1):
                db = org[1] + b * spacing - p[1]
                for c in range(lo[2], hi[2] + 1):
                    dc = org[2] + c * spacing - p[2] if dim == 3 else 0.0
                    r = math.sqrt(da * da + db * db + dc * dc)
                    if r < rs:
                        out_c[(a * shp[1] + b) * shp[2] + c] += volume[j] * kernel_w(r, h, w_norm, kernel)


def shepard_at_points(points, x, volume, values, h, kernel=CUBIC_SPLINE):
    """Kernel-weighted (Shepard) interpolation (2) of particle values at points.

    Parameters
    ----------
    points : (k, dim) float64, m
    x : (n, dim) float64, m
    volume : (n,) float64, m^dim
    values : (n,) float64, any unit
    h : float, m
    kernel : int — kernel code (``sph_server.base.kernels``).

    Returns
    -------
    (k,) float64 — where no particle lies within 2h of a point, the nearest particle's value.
    """
    tree_x = cKDTree(x)
    pairs = cKDTree(points).sparse_distance_matrix(tree_x, 2.0 * h, output_type="ndarray")
    w = np.empty(len(pairs))
    _kernel_values(np.ascontiguousarray(pairs["v"]), float(h), kernel_sigma(float(h), x.shape[1], kernel),
                   kernel, w)
    w *= volume[pairs["j"]]
    num = np.bincount(pairs["i"], weights=w * values[pairs["j"]], minlength=len(points))
    den = np.bincount(pairs["i"], weights=w, minlength=len(points))
    out = np.empty(len(points))
    ok = den > 0
    out[ok] = num[ok] / den[ok]
    if not ok.all():
        _, nearest = tree_x.query(points[~ok])
        out[~ok] = values[nearest]
    return out


# --------------------------------------------------------------------------- 3D methods


def _check_points_values(points, values, dim):
    points = np.ascontiguousarray(points, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != dim:
        raise ValueError(f"points must have shape (n, {dim}), got {points.shape}")
    if values.shape != (points.shape[0],):
        raise ValueError(f"values must have shape ({points.shape[0]},), got {values.shape}")
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(values))):
        raise ValueError("points and values must be finite")
    return points, values


def reconstruct_delaunay(points, values, return_index=False):
    """The paper's surface mesh: Delaunay of (x, y), lifted in z ([Hu16] §4.3).

    Parameters
    ----------
    points : (n, 3) float64, m
        Surface particle positions (from ``surface_detection``).
    values : (n,) float64
        Value per point (temperature, K).
    return_index : bool
        Also return which input point each vertex is (the mesh goes through the points).

    Returns
    -------
    triangles : (m, 3, 3) float64, m
        Oriented so that the projection on (x, y) is counter-clockwise: normals point up
        (+z, out of the material for a crater).
    tri_values : (m,) float64
        Mean of the three vertex values.
    vertex_index : (m, 3) int64, only with ``return_index``
        ``triangles[t, a] == points[vertex_index[t, a]]`` exactly (the coupling's vertex
        deposit, ``sph_server.heat.heat_sources.deposit_vertices``).
    """
    points, values = _check_points_values(points, values, 3)
    # exact (x, y) duplicates: keep the highest z (module docstring)
    order = np.lexsort((-points[:, 2], points[:, 1], points[:, 0]))
    xy = points[order, :2]
    first = np.ones(len(order), dtype=bool)
    first[1:] = np.any(xy[1:] != xy[:-1], axis=1)
    keep = order[first]
    pts, vals = points[keep], values[keep]
    if len(pts) < 3 or np.linalg.matrix_rank(pts[:, :2] - pts[0, :2]) < 2:
        raise ValueError("reconstruct_delaunay needs at least 3 surface points not on one "
                         f"line in (x, y); got {len(pts)} distinct (x, y)")
    simplices = Delaunay(pts[:, :2]).simplices
    tri = pts[simplices]
    e1 = tri[:, 1, :2] - tri[:, 0, :2]
    e2 = tri[:, 2, :2] - tri[:, 0, :2]
    cw = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] < 0
    simplices[cw] = simplices[cw][:, [0, 2, 1]]
    if return_index:
        return pts[simplices], vals[simplices].mean(axis=1), keep[simplices].astype(np.int64)
    return pts[simplices], vals[simplices].mean(axis=1)


def _roi(roi_lo, roi_hi, dim):
    lo = np.asarray(roi_lo, dtype=np.float64)
    hi = np.asarray(roi_hi, dtype=np.float64)
    if lo.shape != (dim,) or hi.shape != (dim,) or not np.all(hi > lo):
        raise ValueError(f"roi_lo, roi_hi must be ({dim},) with roi_hi > roi_lo; "
                         f"got {roi_lo}, {roi_hi}")
    return lo, hi


def _grid_colour(x, volume, h, spacing, lo, hi, kernel):
    """Colour field on the ROI grid from the particles within 2h of the ROI."""
    near = np.all((x >= lo - 2 * h) & (x <= hi + 2 * h), axis=1)
    shape = tuple(int(s) for s in np.floor((hi - lo) / spacing + 1e-9).astype(np.int64) + 1)
    if min(shape) < 2:
        raise ValueError(f"the region of interest must span at least 2 grid nodes per axis "
                         f"(spacing {spacing} m); got {shape}")
    if np.prod(shape) > 64_000_000:
        raise ValueError(f"grid of {shape} nodes is too large; widen spacing or shrink the ROI")
    c = np.empty(int(np.prod(shape)), dtype=np.float64)
    colour_on_grid(np.ascontiguousarray(x[near]), np.ascontiguousarray(volume[near]),
                   float(h), lo, float(spacing), np.array(shape, dtype=np.int64), c, kernel)
    return c.reshape(shape), near


def _check_sph_inputs(x, volume, values, h, spacing, dim):
    x, values = _check_points_values(x, values, dim)
    volume = np.asarray(volume, dtype=np.float64)
    if volume.shape != values.shape or not np.all(volume > 0):
        raise ValueError(f"volume must be ({len(x)},) and > 0 (V = m/rho, m^{dim})")
    if not (np.isfinite(h) and h > 0 and np.isfinite(spacing) and spacing > 0):
        raise ValueError(f"h and spacing must be positive lengths in m, got {h}, {spacing}")
    return x, volume, values


def reconstruct_marching_cubes(x, volume, values, h, spacing, roi_lo, roi_hi, level=0.5,
                               kernel=CUBIC_SPLINE):
    """3D surface keeping undercuts: level ``level`` of the colour function (1), in a ROI box.

    Parameters
    ----------
    x : (n, 3) float64, m
        Material particle positions (all of them or those near the beam; particles farther
        than 2h outside the ROI are ignored).
    volume : (n,) float64, m³
        V_j = m_j/ρ_j.
    values : (n,) float64
        Value per particle (temperature, K), interpolated by (2) to triangle centroids.
    h : float, m
        Smoothing length of the colour kernel (support 2h); ~1.2–1.5 dx.
    spacing : float, m
        Grid spacing, ~dx/2.
    roi_lo, roi_hi : (3,) float64, m
        Corners of the box that is meshed. Where the material crosses the box faces the
        surface is left open there (the tracer needs no closed mesh).
    level : float
        Iso-level, 0.5 = the particles' volume boundary.
    kernel : int
        Kernel code of (1) and (2) (``sph_server.base.kernels``): the solver's ``sim.kernel``.

    Returns
    -------
    triangles : (m, 3, 3) float64, m
        Normals (v1−v0)×(v2−v0) point out of the material (towards lower c). Empty (0, 3, 3)
        if the level is not crossed in the ROI.
    tri_values : (m,) float64
    """
    from skimage.measure import marching_cubes

    x, volume, values = _check_sph_inputs(x, volume, values, h, spacing, 3)
    lo, hi = _roi(roi_lo, roi_hi, 3)
    c, near = _grid_colour(x, volume, h, spacing, lo, hi, kernel)
    if not (c.min() < level < c.max()):
        return np.zeros((0, 3, 3)), np.zeros(0)
    verts, faces, _, _ = marching_cubes(c, level, spacing=(spacing,) * 3,
                                        gradient_direction="descent", allow_degenerate=False)
    # skimage's 'descent' winding gives normals towards higher c; flip to point outwards
    tri = (verts + lo)[faces[:, [0, 2, 1]]]
    cen = tri.mean(axis=1)
    tri_values = shepard_at_points(cen, x[near], volume[near], values[near], h, kernel)
    return tri, tri_values
