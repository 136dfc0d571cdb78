"""Laser heating: the ray tracer's absorbed power as heat sources on the particles (kind
``laser_heating``; paper §4.1, eqs. 8–10, ``sph_server.heat.heat_sources``).

* ``ray_traced`` (a scene with ``[laser]``): :class:`LaserHeating` owns the heat sources of
  the current exchange window (triangle centroids, areas, absorbed intensities), deposits
  them as W/kg on the particles in reach (:meth:`LaserHeating.deposit_sources`), hands them
  again to the matter in reach when particles were deleted or — with
  ``coupling.source_follow = "beam"`` — after every neighbour rebuild (:meth:`after_step`),
  and books the energy it gave (:class:`EnergyBook`): after every step ``deposited_J +=
  dt M Σ m q`` over the free particles and ``source_lost_J += dt max(P_sources − M Σ m q, 0)``.
  The run only passes it the tracer's answer.
* ``held`` (a thermal scene without laser): the specific power ``q_source (n,) W/kg`` set
  by ``Simulation.set_heat_source`` is added to dh of the free particles (held until changed).
* ``none``: no thermal state.

With ``[domain] symmetry`` the sources are deposited on the simulated particles and all
their mirror images (the full body the tracer saw) and each simulated particle takes the
mean of its M images' shares; every energy booked is the full body's (the simulated part's
times M).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sph_server.base import particles as P
from sph_server.heat.heat_sources import deposit, deposit_vertices
from sph_server.base.symmetry import full_body_images, multiplicity, plane_axes
from sph_server.terms import Field, TermBase, term


@dataclass
class EnergyBook:
    """Energies in J, accumulated over the run (``sph_server.run.runner`` module docstring)."""

    laser_J: float = 0.0
    absorbed_J: float = 0.0
    escaped_J: float = 0.0
    lost_J: float = 0.0
    source_lost_J: float = 0.0
    deposited_J: float = 0.0
    enthalpy_initial_J: float = 0.0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@term("laser_heating", "held")
class HeldHeatSource(TermBase):
    """dh += q_source on the free particles while ``sim.heat_source_on`` (module docstring)."""

    name = "heat_source"
    fields = (Field("q_source", "(n,)", "W/kg"),)

    def __init__(self, scene, sim):
        dom = scene.sections.get("domain")
        self.planes = tuple(dom.symmetry) if dom is not None else ()
        #: copies of the simulated part in the full body (1 without symmetry planes)
        self.full_factor = multiplicity(self.planes)
        self.book = EnergyBook()
        self.absorbed_W = 0.0  # the power the current sources carry (full body), W
        self._n_stepped = 0

    def add_rates(self, sim, r):
        if sim.heat_source_on:
            r.dh += np.where(sim.heat_free.view(bool), sim.particles.q_source, 0.0)

    def book_step(self, sim, dt):
        p = sim.particles
        self._n_stepped = p.n
        if sim.heat_source_on:
            free = p.heat_bc == P.HEAT_FREE
            dep_W = self.full_factor * float(np.dot(p.m[free], p.q_source[free]))
            self.book.deposited_J += dt * dep_W
            # absorbed power that reached no particle in this step (below the threshold,
            # out of reach, or its receivers evaporated mid-interval): booked, not dropped
            self.book.source_lost_J += dt * max(self.absorbed_W - dep_W, 0.0)


@term("laser_heating", "ray_traced")
class LaserHeating(HeldHeatSource):
    """Heat sources of the ray tracer's answer, their redeposit and their booking (module
    docstring)."""

    name = "laser_heating"

    def __init__(self, scene, sim):
        super().__init__(scene, sim)
        from sph_server.base.scene_sections import CouplingConfig

        self.cfg = scene.sections.get("coupling") or CouplingConfig()
        self.sym_axes = plane_axes(self.planes)
        self.sources = None  # (centroids (k, dim) m, areas (k,) m^2, intensity (k,) W/m^2)
        #: ``coupling.deposit = "vertices"``: (rows (k, 3) int64, images (k, 3) int64) of the
        #: sources' vertex particles, followed through reordering (-1: deleted)
        self.vertices = None
        self._builds = 0
        if self.cfg.deposit == "vertices" and sim.dim != 3:
            raise ValueError("coupling.deposit = 'vertices' needs a 3D scene (the Delaunay "
                             "surface's vertices are particles only in 3D)")

    def follow_dir(self, dim):
        """The beam direction for ``coupling.source_follow = "beam"``, else None."""
        if self.cfg.source_follow != "beam":
            return None
        d = np.zeros(dim)
        d[-1] = -1.0  # the beam points along -e_{dim-1} (runner.beam_at)
        return d

    def full_body(self, x, *values):
        """Points x (k, 3) of the simulated part and their mirror images (M k, 3), with each
        per-point array of ``values`` repeated alike; unchanged without symmetry planes."""
        if not self.sym_axes:
            return (x, *values)
        return (full_body_images(x, self.sym_axes),
                *(np.tile(v, self.full_factor) for v in values))

    def _deposit(self, sim, cent, areas, intensity, q):
        """Heat sources (eqs. 8–10) into q (n,) W/kg; returns the full body's DepositResult.

        With symmetry planes the sources are deposited on the simulated particles and all
        their mirror images (the full body the tracer saw), and each simulated particle takes
        the mean of its M images' shares: its part of the symmetric body gets exactly 1/M of
        the power the full body receives."""
        cfg = self.cfg
        p = sim.particles
        can = (p.kind != P.KIND_WALL) & (p.heat_bc == P.HEAT_FREE)
        kw = dict(threshold=cfg.intensity_threshold, min_reach=cfg.min_reach_dx * sim.dx,
                  follow=self.follow_dir(sim.dim))
        if cfg.deposit == "vertices":
            return self._deposit_vertices(sim, can, cent, areas, intensity, q, kw)
        if not self.sym_axes:
            return deposit(cent, areas, intensity, p.x, p.m, p.rho, can, q, **kw)
        rows = np.flatnonzero(can)
        M = self.full_factor
        x_img, m_img, rho_img = self.full_body(p.x[rows], p.m[rows], p.rho[rows])
        q_img = np.zeros(M * rows.size)
        dep = deposit(cent, areas, intensity, x_img, m_img, rho_img,
                      np.ones(M * rows.size, dtype=np.bool_), q_img, **kw)
        q[:] = 0.0
        q[rows] = q_img.reshape(M, rows.size).sum(axis=0) / M
        return dep

    def _deposit_vertices(self, sim, can, cent, areas, intensity, q, kw):
        """``coupling.deposit = "vertices"``: P_s / 3 to each vertex particle (live ones; see
        ``heat_sources.deposit_vertices``) into q (n,) W/kg; returns the full body's
        DepositResult. With symmetry planes the vertices are the simulated particles' mirror
        images the mesh was made of, and each simulated particle takes the mean of its M
        images' shares, as with the sources."""
        p = sim.particles
        if self.vertices is None or self.vertices[0].shape[0] != areas.shape[0]:
            raise ValueError("coupling.deposit = 'vertices' needs the mesh's vertex particles "
                             "(deposit_sources(..., vertices=) from a Delaunay surface)")
        v_rows, v_img = self.vertices
        rows = np.flatnonzero(can)
        pos = np.full(p.n, -1, dtype=np.int64)
        pos[rows] = np.arange(rows.size)
        M = self.full_factor
        x_img, m_img = self.full_body(p.x[rows], p.m[rows])
        at = np.where(v_rows >= 0, pos[np.maximum(v_rows, 0)], -1)
        vr = np.where(at >= 0, v_img * rows.size + at, -1)
        q_img = np.zeros(M * rows.size)
        dep = deposit_vertices(vr, cent, areas, intensity, x_img, m_img,
                               np.ones(M * rows.size, dtype=np.bool_), q_img, **kw)
        q[:] = 0.0
        q[rows] = q_img.reshape(M, rows.size).sum(axis=0) / M
        return dep

    def on_permute(self, order):
        """New row r = old row ``order[r]``: the vertex particles follow; deleted ones -1."""
        if self.vertices is None:
            return
        v_rows, v_img = self.vertices
        size = max(int(np.max(order, initial=-1)), int(np.max(v_rows, initial=-1))) + 1
        where = np.full(size, -1, dtype=np.int64)
        where[order] = np.arange(order.size)
        self.vertices = (np.where(v_rows >= 0, where[np.maximum(v_rows, 0)], -1), v_img)

    def deposit_sources(self, sim, cent, areas, intensity, vertices=None):
        """Make the triangles (centroids (k, dim) m, areas (k,) m^2, absorbed intensity (k,)
        W/m^2) this window's heat sources and deposit them; returns the DepositResult.
        ``vertices`` (rows (k, 3) int64, images (k, 3) int64): the particle and mirror image
        of each triangle vertex (``BeamSurface.vertices``), used by ``coupling.deposit =
        "vertices"``."""
        if self.cfg.deposit == "vertices":
            if vertices is None:
                raise ValueError("coupling.deposit = 'vertices' needs the vertex particles of "
                                 "the mesh (a Delaunay surface)")
            self.vertices = (np.asarray(vertices[0], dtype=np.int64).copy(),
                             np.asarray(vertices[1], dtype=np.int64).copy())
        q = np.zeros(sim.particles.n)
        dep = self._deposit(sim, cent, areas, intensity, q)
        # what the sources carry; the per-step shortfall is booked in book_step
        self.absorbed_W = dep.deposited_W + dep.lost_W + dep.below_threshold_W
        self.sources = (cent, areas, intensity)
        sim.set_heat_source(q)
        self._builds = sim.source_epoch
        return dep

    def start_window(self, sim):
        """A window begins (after :meth:`deposit_sources`): rebuilds count from here."""
        self._builds = sim.source_epoch

    def after_step(self, sim):
        """Hand the window's sources to the particles now in reach (eqs. 8–10 again).

        When particles were deleted (evaporated or ejected), so the sources still carry
        Σ I_s A_s instead of losing the deleted particles' share, and — with
        ``coupling.source_follow = "beam"`` — whenever ``sim.source_epoch`` moved on (at every
        neighbour rebuild with ``neighbour_check = "fastest"``; with ``"pairs"`` when the
        fastest-particle bound since the last one passed half the skin, the old build cadence,
        whether or not the list is rebuilt: the particles have moved by up to skin/2 since
        the last one): the sources stay where the ray tracer put
        them and heat the matter that is there now, following the beam to the first matter
        below when the recoil has pushed the old surface away."""
        if self.sources is not None and (sim.particles.n != self._n_stepped or (
                self.cfg.source_follow == "beam" and sim.source_epoch != self._builds)):
            cent, areas, intensity = self.sources
            q = np.zeros(sim.particles.n)
            self._deposit(sim, cent, areas, intensity, q)
            # only the sources changed: with [solver] reuse_rates their part of the rates is
            # replaced, the rest kept (Simulation._replace_heat_sources)
            sim.set_heat_source(q, keep_rates=True)
        self._builds = sim.source_epoch


term("laser_heating", "none")(lambda scene, sim: None)
