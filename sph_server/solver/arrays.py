"""The Simulation's own per-particle arrays: their (re)allocation to the current n, the
masks (mobile, moving, heat_free, solid) and the view with the symmetry ghost rows.

:class:`ArraysMixin` is a base class of :class:`sph_server.solver.simulation.Simulation`;
its methods read and set the Simulation's attributes."""

import functools

import numpy as np

from sph_server.base import particles as P
from sph_server.solid.elastic_solid import activate_reference_spacing, join_solid_velocity, update_solid_state

_EMPTY1 = np.empty(0, dtype=np.float64)
_EMPTY2 = np.empty((0, 0), dtype=np.float64)
_EMPTY3 = np.empty((0, 0, 0), dtype=np.float64)


def _with_ghost_rows(method):
    """Run ``method`` with ``self.particles`` the view of the real and ghost rows.

    With ``[domain] symmetry`` the Simulation's own arrays (masks, scratch, rates, the
    neighbour list) have a row per real particle and per ghost (``sph_server.base.symmetry``);
    inside the Simulation and its terms ``particles`` shows them all, outside (runner,
    phase change, output) only the real particles.  Without symmetry this is a no-op."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        if self.ghosts is None or self._ghost_depth:
            return method(self, *args, **kwargs)
        self._ghost_depth += 1
        self.particles = self.ghosts.view(self._real)
        try:
            return method(self, *args, **kwargs)
        finally:
            self._ghost_depth -= 1
            self.particles = self._real

    return wrapper


class ArraysMixin:
    """:meth:`_allocate` and :meth:`_update_masks` of the Simulation."""

    # ------------------------------------------------------------------ arrays
    def _allocate(self):
        """(Re)allocate per-particle scratch to the current n; keeps rates by row."""
        n, dim = self.particles.n, self.dim
        if n == self._n_alloc:
            return
        old = getattr(self, "a", None)

        def grow(name, shape, dtype=np.float64):
            arr = np.zeros(shape, dtype=dtype)
            prev = getattr(self, name, None)
            if prev is not None and prev.shape[0] > 0:
                k = min(prev.shape[0], shape[0])
                arr[:k] = prev[:k]
            setattr(self, name, arr)

        grow("a", (n, dim))
        grow("drho", (n,))
        grow("a_new", (n, dim))
        grow("drho_new", (n,))
        self.x0 = np.empty((n, dim))
        self.v_start = np.empty((n, dim))
        self.rho_start = np.empty(n)
        if self.has_thermal:
            grow("dh", (n,))
            grow("dh_new", (n,))
            self.h_start = np.empty(n)
            grow("k", (n,))
            grow("c", (n,))
        else:
            self.dh = self.dh_new = self.h_start = _EMPTY1
            self.k = self.c = _EMPTY1
        if self.heat_corrected:
            self.plane_n = np.empty((n, dim))
            self.plane_d = np.empty(n)
            self.T_cond = np.empty(n)
        else:
            self.plane_n, self.plane_d = _EMPTY2, _EMPTY1
        self.norm_c = np.empty(n) if self.heat_normalised else _EMPTY1
        self._geometry_valid = False  # surface planes and normalisation (see _evaluate)
        if self.fluid_on:
            self.rho_eff = np.empty(n)
            self.v_visc = np.empty((n, dim))
        else:
            self.rho_eff = _EMPTY1
            self.v_visc = _EMPTY2
        self.mobile = np.empty(n, dtype=np.int8)
        self.heat_free = np.empty(n, dtype=np.int8)
        if self.elastic:
            grow("S", (n, dim, dim))
            grow("dS", (n, dim, dim))
            grow("dS_new", (n, dim, dim))
            grow("rho_free", (n,))
            grow("T_free", (n,))
            grow("join_pending", (n,), np.int8)
            grow("w_ref", (n,))
            self.S0 = np.empty((n, dim, dim))
            self.sig = np.zeros((n, dim, dim))
            self.R_as = np.zeros((n, dim, dim))
            self.solid = np.zeros(n, dtype=np.int8)
            self.moving = np.empty(n, dtype=np.int8)
            self.fixed = np.empty(n, dtype=np.bool_)
            self.p_wall = np.empty(n) if self.fluid_on else _EMPTY1
            if self.tl:
                for name in ("F_prev", "F_cur"):
                    grow(name, (n, dim, dim))
                grow("tl_in_ref", (n,), np.int8)
                self.tl_Q = np.zeros((n, dim, dim))
                self.tl_Fr = np.zeros((n, dim, dim))
                self.tl_ref = None  # row count or order changed: rebuilt at the masks
            if self.multirate:
                grow("a_fast", (n, dim))
                grow("drho_fast", (n,))
                for name, shape in (("a_fast_new", (n, dim)), ("drho_fast_new", (n,)),
                                    ("a_fast0", (n, dim)), ("drho_fast0", (n,)),
                                    ("dS0", (n, dim, dim)), ("v_sub0", (n, dim)),
                                    ("rho_sub0", (n,)), ("S_sub0", (n, dim, dim)),
                                    ("disp2", (n,)), ("T_n", (n,)), ("T_sub", (n,)),
                                    ("v_end", (n, dim)), ("sig_over_rho2", (n, dim, dim))):
                    setattr(self, name, np.zeros(shape))
        else:
            self.S = self.dS = self.dS_new = self.S0 = _EMPTY3
            self.moving = self.mobile
        self._n_alloc = n
        del old

    def _update_masks(self):
        p = self.particles
        self._wall_rows = None  # follows the mobile mask and the neighbour list
        if self.fluid_on:
            np.logical_and(p.kind == P.KIND_MATTER, p.phase == P.PHASE_LIQUID, out=self.mobile.view(bool))
        else:
            self.mobile[:] = 0
        if self.has_thermal:
            np.equal(p.heat_bc, P.HEAT_FREE, out=self.heat_free.view(bool))
        else:
            self.heat_free[:] = 0
        if self.elastic:
            # rows that become solid now (solidification; every row at the start): they take
            # the velocity of the solid they join once the neighbour list covers them
            fresh = (p.kind == P.KIND_MATTER) & (p.phase == P.PHASE_SOLID) & (self.rho_free == 0.0)
            self.join_pending[fresh] = 1
            self.n_solid = update_solid_state(p.kind, p.phase, p.rho, p.T, self.solid,
                                              self.rho_free, self.T_free, self.S, self.w_ref,
                                              self.w_dp)
            if (self.nbr_start is not None and self.nbr_start.shape[0] == p.n + 1
                    and np.isfinite(self._disp_bound) and self.join_pending.any()):
                join_solid_velocity(self.join_pending, self.solid, p.v, p.x, self.nbr_start,
                                    self.nbr_idx, self.h, self.w_norm, self.kernel)
                # stress free at the spacing it froze at (the artificial stress's f_ij)
                activate_reference_spacing(self.join_pending, self.solid, p.n_transitions, p.x,
                                           self.nbr_start, self.nbr_idx, self.h, self.w_norm,
                                           self.kernel, self.w_dp, self.w_ref)
                self.join_pending[:] = 0
            np.logical_or(self.mobile.view(bool), self.solid.view(bool),
                          out=self.moving.view(bool))
            np.logical_not(self.moving.view(bool), out=self.fixed)
            if self.tl and self.nbr_start is not None and self.nbr_start.shape[0] == p.n + 1:
                # a new reference at every build and every change of the solid set
                if (self.tl_ref is None or self._tl_builds != self.stats.neighbour_builds
                        or not np.array_equal(self.tl_in_ref, self.solid)):
                    self._tl_update_reference()
        self._anything_moves = bool(np.any(self.moving))

    # ------------------------------------------------------------------ hooks
