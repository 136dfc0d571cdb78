"""Particle storage: a structure of arrays with a capacity and an active count.

Every field is a numpy array allocated once with ``capacity`` rows; the public
attributes are views of the first ``n`` rows (``p.x`` is ``(n, dim)``).  Adding
particles within the capacity writes into the spare rows; deleting compacts the
survivors in their order and returns the permutation so that per-particle arrays
held elsewhere can follow.  Capacity grows geometrically only when an ``add`` does
not fit, so a step never reallocates.

This module is the one place that lists every field with its unit (``FIELDS``).
"""

from __future__ import annotations

import numpy as np

# kind codes (docs/internals.md)
KIND_MATTER = 0  # the plate's matter, solid or melt: the phase decides
KIND_WALL = 2  # fixed, never melts

# phase codes
PHASE_SOLID = 0
PHASE_LIQUID = 1

# thermal boundary codes (field ``heat_bc``)
HEAT_FREE = 0  # enthalpy evolves by conduction and sources
HEAT_FIXED = 1  # enthalpy held (isothermal, Dirichlet): conducts, never changes
HEAT_ADIABATIC = 2  # takes no part in conduction

#: name -> (per-particle shape suffix ("dim" for vectors), dtype, unit, meaning)
FIELDS = {
    "x": ("dim", np.float64, "m", "position"),
    "v": ("dim", np.float64, "m/s", "velocity"),
    "m": ((), np.float64, "kg", "mass"),
    "rho": ((), np.float64, "kg/m^3", "density"),
    "p": ((), np.float64, "Pa", "pressure"),
    "h": ((), np.float64, "J/kg", "specific enthalpy (the thermal state)"),
    "T": ((), np.float64, "K", "temperature, from h through sph_server.heat.enthalpy"),
    "phase": ((), np.int8, "-", "0 solid, 1 liquid"),
    "kind": ((), np.int8, "-", "0 matter (solid or melt: the phase decides), 2 wall"),
    "material": ((), np.int8, "-", "index into the scene's material list"),
    "n_transitions": ((), np.int16, "-", "number of phase transitions so far"),
    "q_source": ((), np.float64, "W/kg", "external heat source (laser)"),
    "heat_bc": ((), np.int8, "-", "0 free, 1 fixed temperature, 2 adiabatic"),
    "volume0": ((), np.float64, "m^3", "initial particle volume dx^dim"),
}


class Particles:
    """Structure-of-arrays particle set.

    Parameters
    ----------
    dim : int — 2 or 3.
    capacity : int — rows allocated for every field.

    Attributes
    ----------
    n : int — active particle count; field attributes are views ``[:n]``.
    x, v : (n, dim) float64 (m, m/s); m, rho, p, h, T, q_source, volume0 : (n,) float64;
    phase, kind, material, heat_bc : (n,) int8; n_transitions : (n,) int16.
    See ``FIELDS`` for units.
    """

    def __init__(self, dim: int, capacity: int):
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim}")
        if capacity < 0:
            raise ValueError(f"capacity must be >= 0, got {capacity}")
        self.dim = int(dim)
        self.n = 0
        self._store: dict[str, np.ndarray] = {}
        self._allocate(int(capacity))

    # -- storage ---------------------------------------------------------------
    def _shape(self, name, rows):
        suffix = FIELDS[name][0]
        return (rows, self.dim) if suffix == "dim" else (rows,)

    def _allocate(self, capacity):
        new = {}
        for name, (_, dtype, _, _) in FIELDS.items():
            arr = np.zeros(self._shape(name, capacity), dtype=dtype)
            if name in self._store:
                arr[: self.n] = self._store[name][: self.n]
            new[name] = arr
        self._store = new
        self.capacity = capacity

    def __getattr__(self, name):
        store = self.__dict__.get("_store")
        if store is not None and name in store:
            return store[name][: self.__dict__["n"]]
        raise AttributeError(name)

    def field(self, name: str) -> np.ndarray:
        """View ``[:n]`` of field ``name``."""
        if name not in FIELDS:
            raise KeyError(f"unknown particle field {name!r}; known: {list(FIELDS)}")
        return self._store[name][: self.n]

    # -- add / delete ----------------------------------------------------------
    def add(self, x, **fields) -> slice:
        """Append particles at positions ``x (k, dim)``; other fields by keyword.

        Scalars broadcast.  Unnamed fields are zero.  Returns the slice of the new
        rows.  Grows the capacity (x1.5) only if needed.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"x must have shape (k, {self.dim}), got {x.shape}")
        unknown = set(fields) - set(FIELDS)
        if unknown:
            raise KeyError(f"unknown particle field(s) {sorted(unknown)}")
        k = x.shape[0]
        if self.n + k > self.capacity:
            self._allocate(max(self.n + k, int(1.5 * self.capacity) + 16))
        sl = slice(self.n, self.n + k)
        for name in FIELDS:
            self._store[name][sl] = 0
        self._store["x"][sl] = x
        for name, value in fields.items():
            self._store[name][sl] = value
        self.n += k
        return sl

    def delete(self, mask) -> np.ndarray:
        """Remove particles where ``mask (n,) bool`` is true, keeping the others' order.

        Returns ``keep (n_new,) int64``: the old index of each surviving particle, so
        an array ``a`` held elsewhere follows with ``a = a[keep]``.
        """
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.n,):
            raise ValueError(f"mask must have shape ({self.n},), got {mask.shape}")
        keep = np.flatnonzero(~mask)
        self.permute(keep)
        return keep

    def permute(self, order) -> None:
        """Reorder (and possibly truncate) particles: new row r is old row ``order[r]``."""
        order = np.asarray(order, dtype=np.int64)
        k = order.shape[0]
        for name, arr in self._store.items():
            arr[:k] = arr[: self.n][order]
        self.n = k

    # -- state -----------------------------------------------------------------
    def state(self) -> dict:
        """Copies of the active rows of every field (for checkpoints)."""
        return {name: arr[: self.n].copy() for name, arr in self._store.items()}

    @classmethod
    def from_state(cls, dim: int, state: dict, capacity: int | None = None) -> "Particles":
        """Rebuild from :meth:`state` output; every field in ``FIELDS`` must be present."""
        missing = set(FIELDS) - set(state)
        if missing:
            raise KeyError(f"particle state lacks field(s) {sorted(missing)}")
        n = state["x"].shape[0]
        p = cls(dim, max(n, capacity or 0))
        p.n = n
        for name in FIELDS:
            p._store[name][:n] = state[name]
        return p
