"""Symmetry planes x = 0 and/or y = 0: mirrored ghost particles (``[domain] symmetry``).

A scene with ``[domain] symmetry = ["x", "y"]`` simulates the part ``x > 0, y > 0`` of a
body that is mirror-symmetric about the planes through the beam axis (a quarter of the spot
weld; ``["x"]``, half of the seam weld moving along y).  The body's other parts are
represented by **ghost particles**: for every subset S of the planes, every real particle
``j`` within the neighbour radius ``R = 2h + skin`` of all planes in S gets one ghost at
``M_S x_j`` (the coordinates of the axes in S negated), with ``M_S v_j`` as velocity and every
scalar copied (the classic mirror boundary, e.g. Libersky et al. 1993, J. Comput. Phys. 109,
67, sect. 3; the "periodic / mirror" particles of DualSPHysics and SPHinXsys are the same idea
with a shift in place of the reflection).  Two planes give three ghost sets: across x, across
y and the corner image across both.

Ghosts are sources only.  They sit in the particle store as a tail after the ``n`` real rows
(``Simulation.with_ghosts()`` is the view of all ``n + g`` rows) and their rows of the
neighbour list are empty, so every pair kernel sees them exactly like real neighbours and
never spends work on them as destinations.  Everything a pair loop reads at ``j`` is copied
from the source row with the mirror applied:

* the particle fields (:meth:`SymmetryGhosts.refresh`) before every rate evaluation;
* per-particle intermediate fields of multi-pass terms — the Adami wall state
  (p, rho_eff, v_visc) and the surface-tension normal, curvature and reliability flag
  (:meth:`SymmetryGhosts.copy_vector`, :meth:`SymmetryGhosts.copy_scalar`);
* the rates (a, drho, dh) after the evaluation, so the integrator carries ghosts along as
  exact mirrors and every dt limit sees the full body's rates.

Exactness: a ghost is the bitwise mirror of its source (negation is exact in IEEE
arithmetic), so the neighbourhood of a real particle near a plane is the full body's
neighbourhood; the pair sums differ from a full-body run only in the order of summation
(round-off, about 1e-15 relative per evaluation).

The ghost set is rebuilt at every neighbour rebuild (Verlet: a real particle that comes within
2h of a plane before the next rebuild was within ``2h + skin/2`` at the rebuild, or within
``2h + skin`` with ``neighbour_check = "pairs"``, whose bound takes an image to move as its
source and checks a particle's pairs with its own images by their exact distance:
``sph_server.base.neighbours.pair_closing_bound``); before it,
a real particle that drifted across a plane is reflected back (its ghost and it swap roles,
which changes nothing in the symmetric body).
"""

from __future__ import annotations

import itertools

import numpy as np

from sph_server.base.particles import FIELDS, Particles

#: plane name -> the axis it is normal to (the plane is that coordinate = 0)
PLANE_AXES = {"x": 0, "y": 1}


def plane_axes(names) -> tuple[int, ...]:
    """Axes (sorted) of the symmetry planes ``names`` (e.g. ``("x", "y")`` -> ``(0, 1)``)."""
    return tuple(sorted(PLANE_AXES[nm] for nm in names))


def multiplicity(names) -> int:
    """How many copies of the simulated part make the full body: ``2 ** len(planes)``."""
    return 2 ** len(tuple(names))


def image_signs(axes, dim) -> np.ndarray:
    """(2**len(axes), dim) float64 of +-1: the identity first, then every mirror image."""
    rows = []
    for k in range(len(axes) + 1):
        for sub in itertools.combinations(axes, k):
            s = np.ones(dim)
            s[list(sub)] = -1.0
            rows.append(s)
    return np.array(rows)


def full_body_images(x, axes) -> np.ndarray:
    """Positions of the full body: x (n, dim) and its mirror images, (M n, dim), image-major
    (rows ``k n .. (k+1) n`` are image k of :func:`image_signs`)."""
    signs = image_signs(axes, x.shape[1])
    return np.concatenate([x * s for s in signs], axis=0)


class SymmetryGhosts:
    """The ghost tail of a simulation with symmetry planes.

    Parameters
    ----------
    axes : tuple of int — axes the planes are normal to (0 for x = 0, 1 for y = 0).
    band : float, m — a real particle within ``band`` of a plane gets a ghost across it
        (the neighbour radius 2h + skin).
    dim : int.

    Attributes
    ----------
    n_real : int — real rows at the last :meth:`build` (ghost rows follow them).
    src : (g,) int64 — the real row each ghost copies.
    sign : (g, dim) float64 — +-1 per axis: ghost x = sign * x[src].
    """

    def __init__(self, axes, band, dim):
        self.axes = tuple(int(a) for a in axes)
        if not self.axes or any(a >= dim - 1 for a in self.axes):
            raise ValueError(f"symmetry axes {self.axes} must be horizontal axes of a {dim}D scene")
        self.band = float(band)
        self.dim = int(dim)
        self.n_real = 0
        self.src = np.zeros(0, dtype=np.int64)
        self.sign = np.zeros((0, dim))
        self._sign_cols = [np.zeros(0)] * dim

    @property
    def n_ghost(self) -> int:
        return int(self.src.shape[0])

    @property
    def multiplicity(self) -> int:
        return 2 ** len(self.axes)

    def clear(self, n_real) -> None:
        """No ghosts (after a reordering or deletion, until the next :meth:`build`)."""
        self.n_real = int(n_real)
        self._set(np.zeros(0, dtype=np.int64), np.zeros((0, self.dim)))

    def _set(self, src, sign):
        self.src = src
        self.sign = sign
        self._sign_cols = [np.ascontiguousarray(sign[:, d]) for d in range(self.dim)]

    def fold_back(self, p: Particles) -> int:
        """Reflect real particles that drifted across a plane (x_a < 0): x_a, v_a negated.

        Returns the number of reflected coordinates."""
        count = 0
        for a in self.axes:
            crossed = p.x[:, a] < 0.0
            k = int(np.count_nonzero(crossed))
            if k:
                p.x[crossed, a] = -p.x[crossed, a]
                p.v[crossed, a] = -p.v[crossed, a]
                count += k
        return count

    def build(self, p: Particles) -> None:
        """Choose the ghost set from the real positions and write the ghost rows.

        Grows the particle store if the tail does not fit (the real rows are kept)."""
        n = p.n
        x = p.x
        near = {a: np.abs(x[:, a]) < self.band for a in self.axes}
        srcs, signs = [], []
        for k in range(1, len(self.axes) + 1):
            for sub in itertools.combinations(self.axes, k):
                mask = np.logical_and.reduce([near[a] for a in sub])
                idx = np.flatnonzero(mask)
                s = np.ones((idx.size, self.dim))
                s[:, list(sub)] = -1.0
                srcs.append(idx)
                signs.append(s)
        self.n_real = n
        self._set(np.concatenate(srcs).astype(np.int64), np.concatenate(signs, axis=0))
        need = n + self.n_ghost
        if p.capacity < need:
            p._allocate(max(need, int(1.5 * p.capacity) + 16))
        self.refresh(p)

    def view(self, p: Particles) -> Particles:
        """A Particles view of the real and ghost rows (shares ``p``'s storage, n + g rows).

        Only for reading and writing fields: adding, deleting or permuting goes through
        ``p`` itself."""
        v = object.__new__(Particles)
        v.__dict__.update(dim=p.dim, n=p.n + self.n_ghost, _store=p._store, capacity=p.capacity)
        return v

    # ------------------------------------------------------------------ copies
    def refresh(self, p: Particles, masks=()) -> None:
        """Write every particle field of the ghost rows from their sources (mirrored);
        ``masks``: further per-row arrays of n + g rows (int8 masks) copied as they are."""
        g = self.n_ghost
        if g == 0:
            return
        n, src = self.n_real, self.src
        store = p._store
        for name, (suffix, _, _, _) in FIELDS.items():
            arr = store[name]
            if suffix == "dim":
                self.copy_vector(arr)
            else:
                arr[n:n + g] = arr[src]
        for arr in masks:
            arr[n:n + g] = arr[src]

    def copy_scalar(self, arr) -> None:
        """arr[n + k] = arr[src[k]] for every ghost k (arr has at least n + g rows)."""
        g = self.n_ghost
        if g:
            arr[self.n_real:self.n_real + g] = arr[self.src]

    def copy_vector(self, arr) -> None:
        """arr[n + k, d] = sign[k, d] arr[src[k], d]: a vector field mirrored onto the ghosts."""
        g = self.n_ghost
        if g == 0 or arr.shape[0] == 0:
            return
        n = self.n_real
        for d in range(arr.shape[1]):
            arr[n:n + g, d] = arr[self.src, d] * self._sign_cols[d]

    # ------------------------------------------------------------------ checkpoint
    def state(self) -> dict:
        return {"ghost_src": self.src.copy(), "ghost_sign": self.sign.copy(),
                "ghost_n_real": np.array(self.n_real)}

    def restore(self, p: Particles, state: dict) -> None:
        """Ghost set of a checkpoint (the one its neighbour list was built with)."""
        self.n_real = int(state["ghost_n_real"])
        if self.n_real != p.n:
            raise ValueError(f"checkpoint ghosts follow {self.n_real} real particles, it has {p.n}")
        self._set(np.array(state["ghost_src"], dtype=np.int64),
                  np.array(state["ghost_sign"], dtype=np.float64).reshape(-1, self.dim))
        need = p.n + self.n_ghost
        if p.capacity < need:
            p._allocate(need)
        self.refresh(p)


def ghosts_for_scene(scene, band):
    """:class:`SymmetryGhosts` of a scene's ``[domain] symmetry``, or None without planes."""
    dom = scene.sections.get("domain")
    if dom is None or not dom.symmetry:
        return None
    return SymmetryGhosts(plane_axes(dom.symmetry), band, scene.dim)
