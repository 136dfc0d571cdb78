"""Heat conduction on the specific enthalpy (kind ``conduction``).

Methods, ``[solver] conduction`` (formulas and sources: ``sph_server.heat.heat_conduction``):

* ``cleary_monaghan`` — the pair sum of [CM99] eq. (4.5) as it is;
* ``mirror`` — with the mirror terms of an insulated surface [RL96] and the extrapolated
  wall temperatures (``sph_server.fluid.boundary.wall_temperatures``);
* ``corrected`` (default) — ``mirror`` plus the scalar normalisation of the corrective SPH
  Laplacian [CBC99];
* ``none`` — ``[physics] heat_conduction = false``: dh has no conduction part.

The surface planes and the normalisation depend on the positions, masses, densities and
``heat_bc`` of a particle's neighbours (the normalisation also on their planes, so on the
neighbours of the neighbours): they are computed for every row after every neighbour build,
reordering and refresh (``sim._geometry_valid``; not after a phase change, they do not read
the phase), and then, at the following evaluations, only for the rows whose inputs differ
from those of that computation
(:class:`StaticRows`: a row keeps its plane while no particle of its neighbour list has moved,
its normalisation while no neighbour's plane can have changed) — the same numbers as computing
every row, since an unchanged row's sums see the same values in the same order.  A neighbour
build reorders the rows and lists them anew, yet most rows' supports stay what they were: at
the first evaluation after a build, a row whose entries within 2h hold the same bits (x, m,
rho, heat_bc; for the normalisation and the pairs also the planes) in the same order as those
of its old row at the last full computation, and whose old row still held that computation,
takes its plane, normalisation and listed pairs from there
(:func:`sph_server.heat.conduction_cache.same_support`, :meth:`Conduction.before_rebuild`);
only the others are computed.  With the melt
on, the conduction sum runs inside the melt's pair loop (``sph_server.fluid.wcsph.fluid_rates``,
one pass over the pairs); this term then only prepares its inputs, among them the pairs of the
rigid rows (:func:`sph_server.heat.conduction_cache.rigid_pairs`: distances and kernel
gradients of the rows far from anything that moves, listed once per neighbour build and used
while their rows stay unchanged).  Time-step limit ``diffusion``
(``sph_server.heat.heat_conduction.diffusion_dt``).

An elastic solid moves every row a little at every step, so none of its rows would keep its
geometry.  With ``[solver] solid_conduction_tolerance = tau > 0`` this term sees every solid
particle at a lagged position and density that follow it only once it has moved by more than
``tau dx`` (or its density by more than ``tau``, or ``[solver]
solid_conduction_density_tolerance`` where given): all of the above then runs on that lagged
configuration (:func:`sph_server.heat.conduction_cache.follow_lagged`, whose module docstring
states the error admitted, O(tau)), the melt's loop no longer sums the conduction, and this
term sums it itself, the far rows from their listed pairs
(:func:`sph_server.heat.conduction_cache.heat_rates_listed`).  tau = 0 (default): the live
positions, the arithmetic above bit for bit.
"""

from __future__ import annotations

import numpy as np

from sph_server.base.kernels import support_radius2
from sph_server.base.neighbours import rows_touching
from sph_server.fluid.boundary import wall_temperatures
from sph_server.heat.conduction_cache import (follow_lagged, heat_rates_listed, mark_changed,
                                              plane_changed, rigid_pairs, same_support)
from sph_server.heat.heat_conduction import (diffusion_dt, heat_rates, laplacian_normalisation,
                                             surface_planes)
from sph_server.solver.integrator import SERIAL_BELOW_PAIR_ROWS, serial_below
from sph_server.terms import Field, TermBase, term

_NO_ROWS = np.zeros(0, dtype=np.int8)


class LaggedConfiguration:
    """The particles as the conduction sees them with ``solid_conduction_tolerance``: the
    lagged ``x (n, dim)`` m and ``rho (n,)`` kg/m^3 (``follow_lagged``), the live ``m`` and
    ``heat_bc``; it has the attributes of ``Particles`` that the geometry reads."""

    def __init__(self, x, m, rho, heat_bc):
        self.x, self.m, self.rho, self.heat_bc = x, m, rho, heat_bc
        self.n = x.shape[0]


class StaticRows:
    """The rows whose conduction geometry still holds since the last full computation.

    :meth:`reset` keeps a copy of every row's x, m, rho and heat_bc (the inputs of the
    geometry) when every row was computed, :meth:`keep_planes` a copy of the planes then
    computed.  :meth:`update` marks the rows that differ from the copy since (``moved``,
    cumulative until the next reset, so a row that moved and came back is still recomputed)
    and the rows whose plane can have changed (``near1``: a row with a moved particle in its
    neighbour list, itself included); :meth:`update_planes`, once their planes are
    recomputed, marks the rows whose plane did change (``replaned``, cumulative) and the rows
    whose normalisation or mirror terms can have (``near2``: ``near1`` and every row with a
    ``replaned`` neighbour)."""

    def __init__(self):
        self.n_moved = -1

    def reset(self, p):
        n = p.n
        self.x = p.x.copy()
        self.m = p.m.copy()
        self.rho = p.rho.copy()
        self.bc = p.heat_bc.copy()
        self.moved = np.zeros(n, dtype=np.int8)
        self.near1 = np.zeros(n, dtype=np.int8)
        self.replaned = np.zeros(n, dtype=np.int8)
        self.near_replaned = np.zeros(n, dtype=np.int8)
        self.near2 = np.zeros(n, dtype=np.int8)
        self.n_moved = self.n_replaned = 0
        self.n1 = self.n2 = n
        self.plane_n = self.plane_d = None

    def keep_planes(self, plane_n, plane_d):
        self.plane_n = plane_n.copy()
        self.plane_d = plane_d.copy()

    def update(self, p, nbr_start, nbr_idx) -> bool:
        """Mark what moved; returns True when ``near1`` grew."""
        n_moved = mark_changed(p.x, p.m, p.rho, p.heat_bc, self.x, self.m, self.rho, self.bc,
                               self.moved)
        if n_moved == self.n_moved:
            return False
        self.n_moved = n_moved
        with serial_below(p.n, SERIAL_BELOW_PAIR_ROWS):  # a light pass: see integrator
            self.n1 = rows_touching(self.moved, nbr_start, nbr_idx, self.near1)
        return True

    def update_planes(self, plane_n, plane_d, nbr_start, nbr_idx, grew) -> bool:
        """Mark the rows whose plane changed (none kept: no planes); returns True when
        ``near2`` grew (``grew``: ``near1`` did)."""
        if self.plane_d is not None:
            # every row, the symmetry ghosts' too (their planes are copies of their sources')
            n_re = plane_changed(plane_n, plane_d, self.plane_n, self.plane_d, self.replaned)
            if n_re != self.n_replaned:
                self.n_replaned = n_re
                with serial_below(plane_d.shape[0], SERIAL_BELOW_PAIR_ROWS):
                    rows_touching(self.replaned, nbr_start, nbr_idx, self.near_replaned)
                grew = True
        if grew:
            np.logical_or(self.near1, self.near_replaned, out=self.near2.view(bool))
            self.n2 = int(np.count_nonzero(self.near2))
        return grew


class Conduction(TermBase):
    """Heat conduction (module docstring); reads x, m, rho, T, k, heat_bc; writes dh."""

    kind = "conduction"
    name = "conduction"
    reads_temperature = True
    fields = (Field("plane_n", "(n, dim)", "-"), Field("plane_d", "(n,)", "m"),
              Field("T_cond", "(n,)", "K"), Field("norm_c", "(n,)", "-"))

    def __init__(self, scene, sim):
        if not sim.has_thermal:
            from sph_server.solver.integrator import SolverError

            raise SolverError(f"{scene.path}: physics.heat_conduction needs a material")
        self.method = scene.solver.conduction
        #: tau of ``[solver] solid_conduction_tolerance`` (0: the live positions)
        self.tau = float(getattr(scene.solver, "solid_conduction_tolerance", 0.0))
        #: the density's tolerance (``solid_conduction_density_tolerance``; None: tau)
        tau_rho = getattr(scene.solver, "solid_conduction_density_tolerance", None)
        self.tau_rho = self.tau if tau_rho is None else float(tau_rho)
        #: the lagged configuration is on (an elastic solid and tau > 0; module docstring)
        self.lag = self.tau > 0.0 and sim.elastic
        #: with the melt on, the melt's pair loop sums the conduction (fused), but for a
        #: lagged configuration: this term sums it (heat_rates_listed)
        self.fused = sim.fluid_on and not self.lag
        #: the far rows' pairs are listed (for the fused loop or heat_rates_listed)
        self.listed = self.fused or self.lag
        #: the lagged x (n, dim) m and rho (n,) kg/m^3, and the solid rows that followed
        #: their particle since the start (summed over the evaluations)
        self.x_geo = self.rho_geo = None
        self.n_followed = 0
        self.static = StaticRows()
        #: the rigid rows' pairs for the fused loop: (use (n,) int8, then ``rigid_pairs``' lists)
        e1, ei = np.zeros(0), np.zeros(0, dtype=np.int32)
        self.pairs = (_NO_ROWS, np.zeros(1, dtype=np.int64), ei, e1, e1, ei, e1, e1, e1)
        self._cached = _NO_ROWS
        self._carried = None  # what a neighbour build may carry over (before_rebuild)
        self._pending_carry = None
        #: rows carried at the last build: planes, normalisations, listed pairs (of n)
        self.carried = (0, 0, 0, 0)

    #: carry the geometry of the rows whose support a neighbour build left as it was
    #: (:meth:`before_rebuild`); False: every row is computed after every build
    carry = True
    #: after a build, compute the normalisation in the pass that lists the rigid pairs
    #: (same numbers; False: a pass of its own, as before, for benchmarks/weld_step.py)
    norm_in_pairs = True
    #: after a build, a row whose whole list is its old row's (renumbered) and none of whose
    #: particles changed is found carried without walking its entries (same marks; False:
    #: every row walked, as before: ``conduction_cache.same_support(whole_lists=...)``)
    whole_lists = True

    def before_rebuild(self, sim):
        """Keep what the next evaluation needs to carry rows across the build: the list, the
        normalisation and which rows still hold the reference computation (module docstring
        of :mod:`sph_server.heat.conduction_cache`, :func:`same_support`)."""
        st = self.static
        self._carried = None
        if not (self.carry and sim.heat_normalised and getattr(sim, "_geometry_valid", False)
                and st.plane_d is not None and sim.nbr_start is not None
                and st.x.shape[0] == sim.particles.n):
            return
        nnz = int(sim.nbr_start[-1])
        self._carried = {
            "build": sim.stats.neighbour_builds + 1, "n_real": sim._real.n, "order": None,
            "start": sim.nbr_start.copy(), "idx": sim.nbr_idx[:nnz].copy(),
            "norm_c": sim.norm_c.copy(), "near1": st.near1, "near2": st.near2,
            "in_use": self.pairs[0] if self.pairs[0].shape[0] == st.x.shape[0] else None,
            "pairs": self.pairs,
            "ref": (st.x, st.m, st.rho, st.bc, st.plane_n, st.plane_d)}

    def on_permute(self, order):
        if self.x_geo is not None:  # the lagged state follows its particle
            self.x_geo = self.x_geo[order]
            self.rho_geo = self.rho_geo[order]
        c = self._carried
        if c is not None:  # new row r = old row order[r], composed over the build
            c["order"] = order if c["order"] is None else c["order"][order]

    def _carry_masks(self, sim, p):
        """The rows whose plane and whose normalisation the build carries (int8 masks of
        n rows) and their origin rows, or None (nothing to carry); ``p``: the particles as
        the conduction sees them."""
        c, self._carried = self._carried, None
        if (c is None or c["build"] != sim.stats.neighbour_builds
                or sim._real.n != c["n_real"]):
            return None
        n_real = sim._real.n
        order = c["order"]
        origin = np.arange(n_real, dtype=np.int64) if order is None else np.asarray(order, np.int64)
        if origin.shape[0] != n_real:
            return None
        x0, m0, rho0, bc0, pn0, pd0 = c["ref"]
        ref = (x0, m0, rho0, bc0, pn0, pd0, c["start"], c["idx"])
        now = (p.x, p.m, p.rho, p.heat_bc, sim.plane_n, sim.plane_d, sim.nbr_start, sim.nbr_idx)
        r2max = support_radius2(sim.h)
        plane_rows = np.empty(p.n, dtype=np.int8)
        with serial_below(p.n, SERIAL_BELOW_PAIR_ROWS):
            same_support(now, ref, origin, (c["near1"] == 0).view(np.int8), r2max, False,
                         plane_rows, self.whole_lists)
        return dict(c, origin=origin, now=now, ref_lists=ref, r2max=r2max, plane_rows=plane_rows)

    def _carry_planes(self, sim, carry):
        """Planes of the carried rows from the reference (rows not carried were computed)."""
        rows = np.flatnonzero(carry["plane_rows"])
        o = carry["origin"][rows]
        pn0, pd0 = carry["ref"][4], carry["ref"][5]
        sim.plane_n[rows] = pn0[o]
        sim.plane_d[rows] = pd0[o]

    def _carry_norm(self, sim, carry):
        """Mark the rows whose normalisation is carried (their support and its planes as in
        the reference, the origin's normalisation from it) and copy it; returns the mask of
        the rows to compute."""
        p = sim.particles
        rows = np.empty(p.n, dtype=np.int8)
        with serial_below(p.n, SERIAL_BELOW_PAIR_ROWS):
            same_support(carry["now"], carry["ref_lists"], carry["origin"],
                         (carry["near2"] == 0).view(np.int8), carry["r2max"], True, rows,
                         self.whole_lists)
        carry["norm_rows"] = rows
        idx = np.flatnonzero(rows)
        sim.norm_c[idx] = carry["norm_c"][carry["origin"][idx]]
        todo = (rows == 0).view(np.int8)
        if sim.ghosts is not None:
            todo[sim._real.n:] = 0  # ghost rows: copies of their sources
        return todo

    def _follow(self, sim):
        """The lagged configuration at this evaluation (module docstring)."""
        p = sim.particles
        n = p.n
        if self.x_geo is None or self.x_geo.shape[0] != n:
            x_geo, rho_geo = p.x.copy(), p.rho.copy()
            if self.x_geo is not None:  # particles were added at the end: the others keep theirs
                k = min(n, self.x_geo.shape[0])
                x_geo[:k] = self.x_geo[:k]
                rho_geo[:k] = self.rho_geo[:k]
            self.x_geo, self.rho_geo = x_geo, rho_geo
        self.n_followed += follow_lagged(p.x, p.rho, sim.solid, self.tau * sim.dx,
                                         self.tau_rho, self.x_geo, self.rho_geo)
        return LaggedConfiguration(self.x_geo, p.m, self.rho_geo, p.heat_bc)

    def add_rates(self, sim, r):
        # p: the particles as the conduction sees them (live, or lagged: module docstring)
        p = self._follow(sim) if self.lag else sim.particles
        gh = sim.ghosts
        st = self.static
        T_cond = sim.particles.T
        full = not sim._geometry_valid
        carry = None
        if full:
            carry = self._carry_masks(sim, p) if self._carried is not None else None
            st.reset(p)
            rows1 = rows2 = None  # every row
            if carry is not None:
                rows1 = (carry["plane_rows"] == 0).view(np.int8)
                if gh is not None:
                    rows1[sim._real.n:] = 0  # ghost rows: copies of their sources
            geometry = sim.heat_corrected
        else:
            grew = st.update(p, sim.nbr_start, sim.nbr_idx)
            rows1, rows2 = st.near1, st.near2
            geometry = sim.heat_corrected and st.n_moved > 0
        if geometry:
            with serial_below(st.n1, SERIAL_BELOW_PAIR_ROWS):  # few rows: one thread
                surface_planes(p.x, p.m, p.rho, p.heat_bc, sim.nbr_start, sim.nbr_idx, sim.h,
                               sim.kernel, sim.w_norm, sim.plane_n, sim.plane_d, rows1)
            if carry is not None:
                self._carry_planes(sim, carry)
            if gh is not None:  # ghost rows have no neighbour list: their planes are their sources'
                gh.copy_vector(sim.plane_n)
                gh.copy_scalar(sim.plane_d)
        if full:
            if sim.heat_corrected:
                st.keep_planes(sim.plane_n, sim.plane_d)
        elif st.update_planes(sim.plane_n, sim.plane_d, sim.nbr_start, sim.nbr_idx, grew):
            if self._cached.shape[0] == p.n:  # pairs in use where nothing near them changed
                np.logical_and(self._cached, st.near2 == 0, out=self.pairs[0].view(bool))
        if sim.heat_corrected:
            wall_temperatures(p.x, p.m, p.rho, sim.particles.T, p.heat_bc, sim.nbr_start,
                              sim.nbr_idx, sim.h, sim.kernel, sim.w_norm, sim.T_cond)
            if gh is not None:
                gh.copy_scalar(sim.T_cond)
            T_cond = sim.T_cond
        # after a build the normalisation is computed in the pass that lists the rigid
        # pairs (rigid_pairs' norm: one pass over each row's list for both)
        norm_with_pairs = (full and self.listed and geometry and sim.heat_normalised
                           and self.norm_in_pairs)
        if geometry and sim.heat_normalised:
            if carry is not None:
                rows2 = self._carry_norm(sim, carry)
            if not norm_with_pairs:
                with serial_below(st.n2, SERIAL_BELOW_PAIR_ROWS):
                    laplacian_normalisation(p.x, p.m, p.rho, p.heat_bc, sim.plane_n,
                                            sim.plane_d, sim.nbr_start, sim.nbr_idx, sim.h,
                                            sim.kernel, sim.w_norm, sim.norm_c, rows2)
                if gh is not None:
                    gh.copy_scalar(sim.norm_c)
        if full:
            if self.listed:
                # the rows two neighbours away from anything that moves keep their pairs
                # (lagged: from the melt; the solid's rows that follow drop out as they do)
                ring = np.empty(p.n, dtype=np.int8)
                rows_touching(sim.mobile if self.lag else sim.moving, sim.nbr_start,
                              sim.nbr_idx, ring)
                rows_touching(ring.copy(), sim.nbr_start, sim.nbr_idx, ring)
                self._pending_want = (ring == 0).astype(np.int8)
                self._pending_carry = None
                if carry is not None and carry["in_use"] is not None:
                    keep = np.zeros(p.n, dtype=np.int8)
                    n_real = sim._real.n
                    np.logical_and(carry["norm_rows"][:n_real] != 0,
                                   carry["in_use"][carry["origin"]] != 0,
                                   out=keep[:n_real].view(bool))
                    self._pending_carry = (keep, carry["origin"], carry["pairs"])
                    self.carried = (int(np.count_nonzero(carry["plane_rows"])),
                                    int(np.count_nonzero(carry["norm_rows"])),
                                    int(np.count_nonzero(keep)), p.n)
                self._list_pairs(sim, (rows2, sim.norm_c) if norm_with_pairs else None, p)
                if norm_with_pairs and gh is not None:
                    gh.copy_scalar(sim.norm_c)
            sim._geometry_valid = True
        self.T = T_cond  # the temperatures the pair sum uses (the melt's loop reads them)
        if self.lag:
            live = sim.particles
            heat_rates_listed(p.x, live.m, live.rho, p.rho, T_cond, sim.k, live.heat_bc,
                              sim.plane_n, sim.plane_d, sim.norm_c, sim.nbr_start, sim.nbr_idx,
                              sim.h, sim.kernel, sim.w_norm, *self.pairs, r.dh, True)
        elif not self.fused:
            heat_rates(p.x, p.m, p.rho, T_cond, sim.k, p.heat_bc, sim.plane_n,
                       sim.plane_d, sim.norm_c, sim.nbr_start, sim.nbr_idx, sim.h,
                       sim.kernel, sim.w_norm, r.dh)

    def _list_pairs(self, sim, norm=None, p=None):
        """The rigid rows' pairs (``norm``: and the normalisation, :func:`rigid_pairs`) of
        the particles ``p`` as the conduction sees them (None: ``sim.particles``)."""
        if p is None:
            p = sim.particles
        cached, *lists = rigid_pairs(p.x, p.m, p.rho, p.heat_bc, sim.plane_n, sim.plane_d,
                                     sim.nbr_start, sim.nbr_idx, sim.h, sim.kernel,
                                     sim.w_norm, self._pending_want, self._pending_carry, norm,
                                     symmetric=self.lag)
        self._pending_carry = None
        self._cached = cached
        self.pairs = (cached.copy(), *lists)

    def dt_limits(self, sim):
        sv = sim.scene.solver
        return {"diffusion": diffusion_dt(sim.h, sim.particles.rho, sim.k, sim.c,
                                          sim.particles.heat_bc, sv.diffusion_factor)}


for _method in ("cleary_monaghan", "mirror", "corrected"):
    term("conduction", _method)(lambda scene, sim: Conduction(scene, sim))
term("conduction", "none")(lambda scene, sim: None)
