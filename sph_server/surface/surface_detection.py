"""Surface particles by the cover vector and scan cone (paper §4.2, eqs. 11–12).

Method ([Hu16] §4.2, after its refs. [18–20])
---------------------------------------------
For each candidate particle ``i`` the *cover vector* is

    b_i = Σ_j (x_i − x_j) / |x_i − x_j|          (eq. 11)

over the neighbours ``j`` with ``|x_i − x_j| < radius`` (the paper takes the smoothing
length ``h``). ``b_i`` points away from the neighbours, i.e. *out of* the material. A scan
cone of apex angle ``θ`` is put around ``b_i``; ``i`` is an **interior** particle if at
least one neighbour ``j`` satisfies

    arccos( (x_j − x_i)/|x_j − x_i| · b_i/|b_i| ) ≤ θ/2          (eq. 12)

(a neighbour lies in the direction the cover vector points to), otherwise ``i`` is a
**surface** particle. The default ``θ`` is 60° as in the paper.

The unit cover vector ``b_i/|b_i|`` is also returned: it is the outward surface normal
estimate that reconstruction, heat-source placement and recoil pressure use.

Conventions chosen here (and why)
---------------------------------
* **Zero cover vector.** A particle whose neighbours are placed symmetrically (an interior
  particle of a perfect lattice) has ``b_i = 0`` up to rounding and eq. 12 is undefined.
  If ``|b_i| ≤ ZERO_COVER_REL · n_i`` (``n_i`` = number of neighbours within ``radius``,
  each contributing a unit vector) the particle is fully surrounded and is classified
  **interior**; its normal is written as the zero vector.
* **Isolated particle.** A particle with no neighbour within ``radius`` is classified
  **surface** (an isolated droplet is all surface); its normal is the zero vector.
* **Cone boundary.** The test is inclusive (``≤``, as eq. 12) with a tolerance of
  ``CONE_TOL`` on the cosine, so a lattice neighbour lying *exactly* on the cone boundary
  (e.g. θ = 90° and a diagonal neighbour at 45°) counts as inside, deterministically
  rather than by rounding. ``θ`` must be in (0, π): at θ = π the in-plane neighbours of a
  flat surface lie exactly on the boundary and every flat-surface particle would become
  interior.
* Every neighbour within ``radius`` contributes to ``b_i`` — walls and particles outside
  the candidate region included; only candidates are *classified*. Non-candidates get
  ``out_is_surface = False`` and a zero normal.

Known misclassifications of the method (measured in ``tests/coupling``)
-----------------------------------------------------------------------
* **Irregular particle positions.** On a jittered lattice or after the melt has moved,
  ``b_i`` of an interior particle is small but not zero and points in a random direction;
  if the angular gaps between its neighbour directions exceed θ/2 there, no neighbour lies
  in the cone and the interior particle is wrongly called surface. The error rate grows
  as θ shrinks and as ``radius`` shrinks (fewer neighbour directions). This is the
  "interior particles may be detected as surface particles" of the paper.
* **Concave corners and steps** (the inner corner of a drilled cavity's bottom, a stair
  step of a lattice sphere): ``b_i`` of a particle at a concave corner points diagonally
  out of the corner; with a large θ a neighbour on the other wall falls into the cone and
  an exposed particle is called interior. Larger θ → more such misses.
* **Second-layer particles below a convex edge or corner**: their ``b_i`` leans outwards
  and for small θ there may be no neighbour in the narrow cone, so a hidden particle is
  called surface. Smaller θ → more such false positives.
* The result depends on θ (the paper's "detection of different surface particles
  depending on different apex angles").

Reference: [Hu16] H. Hu, P. Eberhard, F. Fetzer, P. Berger, "Towards multiphysics simulation
of deep penetration laser welding using smoothed particle hydrodynamics", §4.2.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sph_server.base.kernels import distance2

__all__ = [
    "DEFAULT_THETA_RAD",
    "ZERO_COVER_REL",
    "CONE_TOL",
    "detect_surface",
    "detect_surface_kernel",
]

#: Default scan-cone apex angle θ, rad (60°, [Hu16] §4.2).
DEFAULT_THETA_RAD = math.radians(60.0)
#: |b_i| at or below ZERO_COVER_REL × (number of neighbours) counts as a zero cover vector.
ZERO_COVER_REL = 1e-9
#: Tolerance on cos(angle) in eq. 12, so neighbours exactly on the cone boundary count as inside.
CONE_TOL = 1e-12


@njit(cache=True)
def detect_surface_kernel(x, nbr_start, nbr_idx, radius, theta_rad, candidate_mask,
                          out_is_surface, out_normal):
    """Cover vector (eq. 11) and scan-cone test (eq. 12) for every candidate particle.

    Parameters
    ----------
    x : (n, dim) float64, m
        Particle positions, dim 2 or 3.
    nbr_start : (n+1,) int64
        CSR offsets of the neighbour list (``docs/internals.md``).
    nbr_idx : (nnz,) int32
        CSR neighbour indices; the list may reach farther than ``radius`` (it is filtered).
    radius : float, m
        Only neighbours with ``|x_i − x_j| < radius`` take part (the paper's ``h``).
    theta_rad : float, rad
        Apex angle θ of the scan cone, in (0, π).
    candidate_mask : (n,) bool
        Particles to classify (the region around the beam).
    out_is_surface : (n,) bool, output
        True for candidates detected as surface particles, False otherwise.
    out_normal : (n, dim) float64, output
        Unit cover vector b_i/|b_i| of candidates (outward normal estimate); zero where
        ``b_i`` is zero (see module docstring) and for non-candidates.
    """
    n = x.shape[0]
    dim = x.shape[1]
    cos_half = math.cos(0.5 * theta_rad) - CONE_TOL
    r2max = radius * radius
    b = np.zeros(dim)
    for i in range(n):
        out_is_surface[i] = False
        for d in range(dim):
            out_normal[i, d] = 0.0
        if not candidate_mask[i]:
            continue
        for d in range(dim):
            b[d] = 0.0
        count = 0
        for k in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[k]
            r2 = distance2(x, i, x, j)
            if r2 >= r2max or r2 == 0.0:
                continue
            inv_r = 1.0 / math.sqrt(r2)
            for d in range(dim):
                b[d] += (x[i, d] - x[j, d]) * inv_r
            count += 1
        if count == 0:
            out_is_surface[i] = True  # isolated particle
            continue
        bnorm = 0.0
        for d in range(dim):
            bnorm += b[d] * b[d]
        bnorm = math.sqrt(bnorm)
        if bnorm <= ZERO_COVER_REL * count:
            continue  # fully surrounded: interior, zero normal
        for d in range(dim):
            b[d] /= bnorm
        interior = False
        for k in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[k]
            r2 = 0.0
            dot = 0.0
            for d in range(dim):
                dd = x[j, d] - x[i, d]
                r2 += dd * dd
                dot += dd * b[d]
            if r2 >= r2max or r2 == 0.0:
                continue
            if dot >= cos_half * math.sqrt(r2):
                interior = True
                break
        out_is_surface[i] = not interior
        for d in range(dim):
            out_normal[i, d] = b[d]


def detect_surface(x, nbr_start, nbr_idx, radius, theta_rad=DEFAULT_THETA_RAD,
                   candidate_mask=None, out_is_surface=None, out_normal=None):
    """Classify candidate particles as surface / interior (eqs. 11–12 of [Hu16]).

    Checks the inputs, allocates missing outputs and calls :func:`detect_surface_kernel`
    (see it for the arrays' meaning).

    Parameters
    ----------
    x : (n, dim) float64, m
    nbr_start : (n+1,) int64
    nbr_idx : (nnz,) int32
    radius : float, m
        Neighbour radius of eq. 11; must not exceed the radius the list was built with.
    theta_rad : float, rad
        Scan-cone apex angle in (0, π); default 60°.
    candidate_mask : (n,) bool or None
        Particles to classify; None = all.
    out_is_surface : (n,) bool or None
    out_normal : (n, dim) float64 or None

    Returns
    -------
    is_surface : (n,) bool
    normal : (n, dim) float64, unit outward cover vector (0 where undefined)
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] not in (2, 3):
        raise ValueError(f"x must have shape (n, 2) or (n, 3), got {x.shape}")
    n = x.shape[0]
    nbr_start = np.asarray(nbr_start)
    nbr_idx = np.asarray(nbr_idx)
    if nbr_start.shape != (n + 1,):
        raise ValueError(f"nbr_start must have shape ({n + 1},), got {nbr_start.shape}")
    if nbr_start.dtype != np.int64 or nbr_idx.dtype != np.int32:
        raise ValueError("nbr_start must be int64 and nbr_idx int32 "
                         f"(got {nbr_start.dtype}, {nbr_idx.dtype})")
    if n and (nbr_start[0] != 0 or nbr_start[-1] != nbr_idx.shape[0]):
        raise ValueError("nbr_start must start at 0 and end at len(nbr_idx)")
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be a positive finite length in m, got {radius}")
    if not (0.0 < theta_rad < math.pi):
        raise ValueError(f"theta_rad must be in (0, pi), got {theta_rad}")
    if candidate_mask is None:
        candidate_mask = np.ones(n, dtype=np.bool_)
    candidate_mask = np.asarray(candidate_mask)
    if candidate_mask.shape != (n,) or candidate_mask.dtype != np.bool_:
        raise ValueError(f"candidate_mask must be a ({n},) bool array")
    if out_is_surface is None:
        out_is_surface = np.empty(n, dtype=np.bool_)
    if out_normal is None:
        out_normal = np.empty((n, x.shape[1]), dtype=np.float64)
    if out_is_surface.shape != (n,) or out_normal.shape != x.shape:
        raise ValueError("out_is_surface must be (n,) and out_normal (n, dim)")
    detect_surface_kernel(x, nbr_start, nbr_idx, float(radius), float(theta_rad),
                          candidate_mask, out_is_surface, out_normal)
    return out_is_surface, out_normal
