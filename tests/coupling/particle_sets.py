"""Particle sets with known geometry and a cKDTree CSR neighbour list, for the coupling tests.

The neighbour list follows ``docs/internals.md``: ``nbr_start (n+1,) int64``,
``nbr_idx (nnz,) int32``, all ``j != i`` with ``|x_i - x_j| < r``. It is built here with
scipy's cKDTree so these tests do not depend on ``sph_server.base.neighbours``.
"""

import numpy as np
from scipy.spatial import cKDTree


def csr_neighbours(x, r):
    """CSR neighbour list of all pairs with 0 < |x_i - x_j| < r (cKDTree, outside numba)."""
    n = x.shape[0]
    pairs = cKDTree(x).query_pairs(np.nextafter(r, 0.0), output_type="ndarray")
    i = np.concatenate([pairs[:, 0], pairs[:, 1]])
    j = np.concatenate([pairs[:, 1], pairs[:, 0]])
    order = np.lexsort((j, i))
    i, j = i[order], j[order]
    nbr_start = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(i, minlength=n), out=nbr_start[1:])
    return nbr_start, j.astype(np.int32)


def lattice(lo, hi, dx):
    """Cubic lattice of spacing dx with points at lo + dx/2 + k dx inside [lo, hi] (per axis).

    Each point stands for the cube of side dx around it, so a shape filled this way has the
    volume (number of points) * dx**dim.
    """
    axes = [np.arange(a + 0.5 * dx, b, dx) for a, b in zip(lo, hi)]
    grids = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=1)


def lattice_exposure(x, inside, dx):
    """Ground truth on a lattice: 'exposed' and 'buried' flags per point.

    ``inside(points) -> bool array`` says whether a lattice site holds material. A point is
    *exposed* if one of its 2*dim face-neighbour sites is empty (the outside sees it along an
    axis), *buried* if all of its 3**dim - 1 surrounding sites (faces, edges, corners) are
    filled. Points that are neither (only an edge or corner site empty) are ambiguous and
    left out of the scores.
    """
    dim = x.shape[1]
    offs = np.array(np.meshgrid(*[[-1, 0, 1]] * dim, indexing="ij")).reshape(dim, -1).T
    offs = offs[np.any(offs != 0, axis=1)]
    face = np.sum(np.abs(offs), axis=1) == 1
    filled = np.stack([inside(x + dx * o) for o in offs], axis=1)
    exposed = ~np.all(filled[:, face], axis=1)
    buried = np.all(filled, axis=1)
    return exposed, buried
