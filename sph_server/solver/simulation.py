"""The SPH simulation: particles + neighbour list + physics terms + time stepping.

``Simulation`` ties together the four separate things (SPHinXsys): particle storage
(``sph_server.base.particles``), neighbour relations (``sph_server.base.neighbours``), local physics
(the scene's terms, ``sph_server.terms``) and the execution loop (``integrator``)::

    sim = Simulation.from_scene(scene)   # the terms from build_terms(scene, sim)
    sim.set_heat_source(q)               # q : (n,) float64 W/kg, held until changed
    sim.advance_to(t)                    # steps, each with every term's after-step

A step (:meth:`Simulation.step`) is: neighbours if the particles moved past half the skin,
dt from every term's ``dt_limits``, predict, zero the rates and add every term's
``add_rates`` (``sph_server.terms.KINDS`` order), correct (a non-finite state: undo, halve
dt, retry); :meth:`Simulation.advance` then calls every term's ``book_step`` and
``after_step`` (phase change, deletion, redeposit).  :meth:`register_term` adds a term
beside the scene's (``sph_server.terms.LegacyTerm`` gives the older duck-typed interface
the protocol).  A term that is off is never built and allocates nothing (fluid off: no
pressure, wall or momentum arrays; heat conduction off: no conductivity arrays, no
conduction loop).  Checkpoint state: ``sph_server.solver.simulation_state``; the scene's boxes as
particles: ``sph_server.base.scene_particles``.

Solid particles (kind 0, phase solid) follow ``[physics] solid``:

* ``"rigid"`` (default): they stay where they are, are Adami walls for the melt
  (``sph_server.fluid.boundary``) and only conduct heat; ``mobile`` (kind 0 and liquid) is the
  set that moves.
* ``"elastic"``: they are a thermo-elastic SPH solid (``sph_server.solid.elastic_solid``) and
  move: ``moving`` = liquid or solid is integrated by the same predict/correct step, with
  the deviatoric stress ``S : (n, dim, dim) Pa`` as integrated state beside rho
  (``sim.S``, zero off the solid; it follows the particles through every reordering and
  deletion and is in the checkpoint).  Solid pressure comes from the elastic equation of
  state with the thermal reference density, their momentum from ``sigma = -p I + S`` with
  the artificial stress; the melt still sees the solid as (moving) Adami walls and the
  solid takes the reaction of that force, pair by pair, so momentum is conserved across
  the interface (``sph_server.solid.elastic_solid.solid_rates``); walls (kind 2) stay fixed and
  clamp the solid.  Melting (``PhaseChangeStep`` then ``refresh_masks``) turns a solid
  particle into fluid with S = 0 and Tait pressure; solidification makes a fluid particle
  solid, stress free at its current density and temperature.  The time step gets the
  ``"elastic"`` limit ``cfl h / (c_p + |v|max)``, ``c_p = sqrt((K + 2 mu (1 - 1/dim))/rho_s)``.
  With ``[solver] solid_substeps`` = N > 1 or ``"auto"`` (N = 256) the melt step may be
  up to N of those: the solid's own stress and motion advance in ``k = ceil(dt/dt_solid)``
  substeps inside it while the melt-solid forces are exchanged at the melt step, the
  solid holding the melt's force over the substeps and the melt seeing the solid's mean
  velocity (multiple time stepping of [Zhang21]; :meth:`Simulation._multirate_step`).
  The rigid path does none of this work.

[Zhang21] C. Zhang, M. Rezavand, X. Hu, A multi-resolution SPH method for fluid-structure
    interactions, J. Comput. Phys. 429 (2021) 110028, sect. 3.3 (multiple time steps: the
    solid's acoustic substeps inside the fluid's step, with the fluid force held and the
    solid's time-averaged velocity seen by the fluid).
[TBM92] M. Tuckerman, B.J. Berne, G.J. Martyna, Reversible multiple time scale molecular
    dynamics, J. Chem. Phys. 97 (1992) 1990 (the impulse split, r-RESPA).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from sph_server.base import particles as P
from sph_server.solid.elastic_solid import (PAIRS_INTERNAL, elastic_moduli, elastic_stress,
                                      solid_kick, solid_rates, solid_substep_correct,
                                      solid_substep_predict, update_solid_state)
from sph_server.solver.integrator import (SERIAL_BELOW_ROWS, SolverError, correct, correct_stress,
                                   first_nonfinite, max_speed_accel, predict, predict_stress,
                                   select_dt, serial_below)
from sph_server.base.kernels import SUPPORT_FACTOR, kernel_code, kernel_sigma, kernel_w
from sph_server.base.neighbours import build_cell_list, cell_order
from sph_server.base.symmetry import ghosts_for_scene
from sph_server.base.scene_particles import particles_from_scene, scene_materials
from sph_server.solver.simulation_state import restore_simulation, simulation_state
from sph_server.solver.step_stats import SimulationStats  # noqa: F401  (re-exported)
from sph_server.terms import LegacyTerm, Rates, build_terms

# the scene's particles and material (tests import them from here by their former names)
_particles_from_scene, _scene_materials = particles_from_scene, scene_materials

_EMPTY1 = np.empty(0, dtype=np.float64)
_EMPTY2 = np.empty((0, 0), dtype=np.float64)
_EMPTY3 = np.empty((0, 0, 0), dtype=np.float64)

#: ``[solver] solid_substeps = "auto"``: at most this many solid substeps per melt step
AUTO_SOLID_SUBSTEPS = 256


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


class Simulation:
    """A running SPH simulation (build it with :meth:`from_scene`).

    Attributes
    ----------
    particles : sph_server.base.particles.Particles
    t : float, s — simulated time.
    dt : float, s — the last step's dt (0 before the first step).
    stats : SimulationStats
    h : float, m — smoothing length;  dx : float, m — particle spacing.
    nbr_start, nbr_idx : CSR neighbour list (radius 2h + skin).
    mobile : (n,) int8 — liquid particles (kind 0, phase liquid) when the fluid is on.
    moving : (n,) int8 — particles integrated in x, v, rho: ``mobile`` itself for a rigid
        solid; liquid or solid with ``[physics] solid = "elastic"``.
    elastic : bool — ``[physics] solid == "elastic"``; then also ``S (n, dim, dim) Pa``
        (deviatoric stress, integrated), ``dS`` (its rate, Pa/s), ``solid (n,) int8``,
        ``rho_free (n,) kg/m^3`` and ``T_free (n,) K`` (each solid particle's stress-free
        state), ``K, mu`` (Pa) and ``c_solid`` (m/s, P-wave speed).
    """

    def __init__(self, scene, particles, materials=(), params_table=None):
        self.scene = scene
        self.particles = particles
        self._real = particles
        self._ghost_depth = 0
        self.dim = particles.dim
        self.materials = tuple(materials)
        self.params_table = params_table
        self.has_thermal = params_table is not None
        sv = scene.solver
        self.dx = sv.dx
        self.h = sv.h_over_dx * sv.dx
        self.kernel = kernel_code(sv.kernel)
        self.sigma = kernel_sigma(self.h, self.dim, self.kernel)
        self.support = SUPPORT_FACTOR * self.h
        self.skin = sv.skin_factor * self.support
        #: symmetry ghosts (``[domain] symmetry``) or None
        self.ghosts = ghosts_for_scene(scene, self.support + self.skin)
        if self.ghosts is not None:
            self.ghosts.clear(particles.n)
        self.t = 0.0
        self.dt = 0.0
        self.stats = SimulationStats()
        self._permute_listeners = []
        self.heat_source_on = False
        self._trial_dt = 0.0
        self._setup_physics()
        #: the physics terms, in the order of ``sph_server.terms.KINDS`` (then those added
        #: with :meth:`register_term`)
        self.terms = build_terms(scene, self)
        self._connect_terms()
        self.nbr_start = None
        self.nbr_idx = None
        self._nbr_buffer = None
        self._disp_bound = math.inf
        self._n_alloc = -1
        self._rates_valid = False
        self._wall_rows = None  # boundary rows with liquid in their neighbour list

    # ------------------------------------------------------------------ building
    @classmethod
    def from_scene(cls, scene) -> "Simulation":
        """Particles from the scene's boxes, physics from ``[physics]`` and ``[fluid]``."""
        materials, params_table = scene_materials(scene)
        particles = particles_from_scene(scene, materials, params_table)
        sim = cls(scene, particles, materials, params_table)
        sim._initialise()
        return sim

    def _setup_physics(self):
        sc = self.scene
        ph, fl = sc.physics, sc.fluid
        mat = self.materials[0] if self.materials else None
        self.fluid_on = ph.fluid
        self.heat_on = ph.heat_conduction
        # boundary-consistent conduction (mirror terms, extrapolated wall temperatures)
        self.heat_corrected = self.heat_on and sc.solver.conduction != "cleary_monaghan"
        self.heat_normalised = self.heat_on and sc.solver.conduction == "corrected"
        if self.heat_on and not self.has_thermal:
            raise SolverError(f"{sc.path}: physics.heat_conduction needs a material")
        self.rho0 = fl.rho0 if fl.rho0 is not None else (mat.rho_l if mat else 1.0)
        self.c0 = fl.c0 if fl.c0 is not None else 0.0
        self.gamma = fl.gamma
        self.B = self.rho0 * self.c0 ** 2 / self.gamma if self.c0 > 0 else 0.0
        self.p_bg = fl.background_pressure
        self.alpha = fl.alpha if ph.artificial_viscosity else 0.0
        if ph.laminar_viscosity:
            self.nu = fl.nu if fl.nu is not None else mat.mu_l / mat.rho_l
        else:
            self.nu = 0.0
        self.delta = fl.delta if ph.delta_sph else 0.0
        self.no_slip = ph.no_slip_walls
        self.gravity = np.zeros(self.dim)
        if ph.gravity:
            self.gravity[-1] = -fl.g
        self.elastic = ph.solid == "elastic"
        if self.elastic:
            if mat is None:
                from sph_server.base.scene import SceneError

                raise SceneError(f"{sc.path}: physics.solid = 'elastic' needs a material "
                                 "(E, nu, alpha_lin, rho_s)")
            self.K, self.mu = elastic_moduli(mat.E, mat.nu, self.dim)
            self.c2_solid = self.K / mat.rho_s
            self.c_solid = math.sqrt((self.K + 2.0 * self.mu * (1.0 - 1.0 / self.dim))
                                     / mat.rho_s)
            self.alpha_lin = mat.alpha_lin
            self.eps_as = ph.solid_artificial_stress
            self.n_as = 4.0  # [GMS01, sect. 4]
            self.alpha_solid = ph.solid_viscosity
            self.w_dp = kernel_w(self.dx, self.h, self.sigma, self.kernel)
            self.n_solid = 0
        n_sub = sc.solver.solid_substeps
        #: most solid substeps per melt step (1: none, the solid's dt limits every step)
        self.substeps_cap = AUTO_SOLID_SUBSTEPS if n_sub == "auto" else int(n_sub)
        self.multirate = self.elastic and self.substeps_cap > 1

    @_with_ghost_rows
    def _initialise(self):
        """Masks, scratch arrays, first neighbour list and the rates at t = 0."""
        self._rebuild_neighbours()
        if self.elastic and self.scene.physics.solid_T_ref is not None:
            # the boxes' lattice is the stress-free state at solid_T_ref, not at their T
            self.T_free[self.solid.view(bool)] = self.scene.physics.solid_T_ref
        self._evaluate(self.a, self.drho, self.dh, self.dS)
        if self.has_thermal:
            self._thermal(self.particles.h)
        self._rates_valid = True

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
        self.v0 = np.empty((n, dim))
        self.rho_0 = np.empty(n)
        if self.has_thermal:
            grow("dh", (n,))
            grow("dh_new", (n,))
            self.h0 = np.empty(n)
            grow("k", (n,))
            grow("c", (n,))
        else:
            self.dh = self.dh_new = self.h0 = _EMPTY1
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
            self.S0 = np.empty((n, dim, dim))
            self.sig = np.zeros((n, dim, dim))
            self.R_as = np.zeros((n, dim, dim))
            self.solid = np.zeros(n, dtype=np.int8)
            self.moving = np.empty(n, dtype=np.int8)
            self.fixed = np.empty(n, dtype=np.bool_)
            self.p_wall = np.empty(n) if self.fluid_on else _EMPTY1
            if self.multirate:
                grow("a_fast", (n, dim))
                grow("drho_fast", (n,))
                for name, shape in (("a_fast_new", (n, dim)), ("drho_fast_new", (n,)),
                                    ("a_fast0", (n, dim)), ("drho_fast0", (n,)),
                                    ("dS0", (n, dim, dim)), ("v_sub0", (n, dim)),
                                    ("rho_sub0", (n,)), ("S_sub0", (n, dim, dim)),
                                    ("disp2", (n,)), ("T_n", (n,)), ("T_sub", (n,)),
                                    ("v_end", (n, dim))):
                    setattr(self, name, np.zeros(shape))
        else:
            self.S = self.dS = self.dS_new = self.S0 = _EMPTY3
            self.moving = self.mobile
        self._n_alloc = n
        del old

    def _update_masks(self):
        p = self.particles
        self._wall_rows = None  # follows the mobile mask and the neighbour list
        self._geometry_valid = False
        if self.fluid_on:
            np.logical_and(p.kind == P.KIND_MATTER, p.phase == P.PHASE_LIQUID, out=self.mobile.view(bool))
        else:
            self.mobile[:] = 0
        if self.has_thermal:
            np.equal(p.heat_bc, P.HEAT_FREE, out=self.heat_free.view(bool))
        else:
            self.heat_free[:] = 0
        if self.elastic:
            self.n_solid = update_solid_state(p.kind, p.phase, p.rho, p.T, self.solid,
                                              self.rho_free, self.T_free, self.S)
            np.logical_or(self.mobile.view(bool), self.solid.view(bool),
                          out=self.moving.view(bool))
            np.logical_not(self.moving.view(bool), out=self.fixed)
        self._anything_moves = bool(np.any(self.moving))

    # ------------------------------------------------------------------ hooks
    @property
    def n_real(self) -> int:
        """Simulated (real) particles: ``particles.n`` outside the Simulation's own methods."""
        return self._real.n

    def with_ghosts(self):
        """Particles view of the real rows followed by the symmetry ghosts (``particles`` itself
        without symmetry): the rows ``nbr_start`` / ``nbr_idx`` index."""
        if self.ghosts is None:
            return self._real
        return self.ghosts.view(self._real)

    @_with_ghost_rows
    def refresh_masks(self) -> None:
        """Recompute the mobile / heat masks after phases changed outside a step."""
        if self.particles.n != self._n_alloc:
            self._allocate()
        self._update_masks()
        self._rates_valid = False

    @_with_ghost_rows
    def refresh_neighbours(self) -> None:
        """Build the neighbour list now (it is otherwise built lazily by :meth:`step`)."""
        self._rebuild_neighbours()
        self._rates_valid = False

    def _connect_terms(self):
        by_kind = {t.kind: t for t in self.terms}
        fluid = by_kind.get("fluid")
        if fluid is not None:  # the melt's pair loop carries the conduction sum
            fluid.conduction = by_kind.get("conduction")
        self._T_each_eval = self.has_thermal and any(t.reads_temperature for t in self.terms)

    def term(self, kind: str):
        """The term of ``kind`` (``sph_server.terms.KINDS``), or None when it is off."""
        return next((t for t in self.terms if t.kind == kind), None)

    def register_term(self, term) -> None:
        """Add a physics term beside the scene's: an object with ``name`` and
        ``add_rates(sim, a, dh)``, optional ``dt_limit(sim) -> float`` (s),
        ``after_step(sim)`` and ``on_permute(order)`` (``sph_server.terms.LegacyTerm``);
        it runs after the scene's terms."""
        wrapped = LegacyTerm(term)
        if any(t.name == term.name for t in self.terms):
            raise ValueError(f"a term named {term.name!r} is already registered")
        self.terms.append(wrapped)
        self._connect_terms()
        self._rates_valid = False

    def set_heat_source(self, q_source) -> None:
        """Set the external heating ``q_source : (n,) float64 W/kg`` (held until changed)."""
        if not self.has_thermal:
            raise SolverError("external heating needs a thermal state: give the scene a material")
        q = np.asarray(q_source, dtype=np.float64)
        if q.shape != (self.particles.n,):
            raise ValueError(f"q_source must have shape ({self.particles.n},), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError("q_source contains non-finite values")
        self.particles.q_source[:] = q
        self.heat_source_on = True
        self._rates_valid = False

    @_with_ghost_rows
    def refresh(self) -> None:
        """Call after changing particle fields by hand (h, x, v, rho, phase, kind, ...):
        masks, temperatures and the rates are recomputed before the next step."""
        self._allocate()
        self._update_masks()
        if self.has_thermal:
            self._thermal(self.particles.h)
        self._disp_bound = math.inf
        self._rates_valid = False

    def add_permute_listener(self, fn) -> None:
        """``fn(order)`` is called whenever particles are reordered or deleted
        (new row r = old row ``order[r]``)."""
        self._permute_listeners.append(fn)

    @_with_ghost_rows
    def delete_particles(self, mask) -> np.ndarray:
        """Delete particles (mask (n,) bool); returns the kept old indices."""
        keep = np.flatnonzero(~np.asarray(mask, dtype=bool)[: self._real.n])
        self._apply_order(keep)
        self._disp_bound = math.inf
        self._rates_valid = False
        return keep

    @_with_ghost_rows
    def add_particles(self, x, **fields) -> slice:
        """Add particles (see ``Particles.add``); their rates start at zero."""
        if self.ghosts is not None:
            self._clear_ghosts()  # the new rows overwrite the ghost tail
        sl = self._real.add(x, **fields)
        self._allocate()
        self._disp_bound = math.inf
        self._rates_valid = False
        return sl

    def _clear_ghosts(self):
        self.ghosts.clear(self._real.n)
        if self._ghost_depth:
            self.particles = self.ghosts.view(self._real)

    def _apply_order(self, order):
        self._real.permute(order)
        if self.ghosts is not None:
            self._clear_ghosts()
        self._wall_rows = None
        n_old = self._n_alloc
        for name in ("a", "drho", "dh", "k", "c", "S", "dS", "rho_free", "T_free",
                     "a_fast", "drho_fast"):
            arr = getattr(self, name, None)
            if arr is not None and arr.shape[0] == n_old and n_old > 0:
                setattr(self, name, arr[order])
        self._n_alloc = -1
        self._allocate()
        for term in self.terms:
            term.on_permute(order)
        for fn in self._permute_listeners:
            fn(order)

    # ------------------------------------------------------------------ neighbours
    def _rebuild_neighbours(self):
        radius = self.support + self.skin
        if self.ghosts is not None:
            self._clear_ghosts()
            self.ghosts.fold_back(self._real)
        p = self._real
        self._allocate()
        order = cell_order(p.x, radius)
        if np.any(order != np.arange(order.shape[0])):
            self._apply_order(order)
        rows = None
        if self.ghosts is not None:
            self.ghosts.build(self._real)
            self.particles = self.ghosts.view(self._real)
            p = self.particles
            rows = self._real.n
        self._allocate()
        self.nbr_start, self.nbr_idx = build_cell_list(p.x, radius, self._nbr_buffer, rows)
        if self._nbr_buffer is None or self._nbr_buffer.shape[0] < self.nbr_idx.shape[0]:
            self._nbr_buffer = np.empty(int(self.nbr_idx.shape[0] * 1.2) + 16, dtype=np.int32)
            self.nbr_start, self.nbr_idx = build_cell_list(p.x, radius, self._nbr_buffer, rows)
        self._disp_bound = 0.0
        self.stats.neighbour_builds += 1
        self._update_masks()

    # ------------------------------------------------------------------ rates
    def _thermal(self, h):
        from sph_server.heat.heat_conduction import thermal_fields

        p = self.particles
        with serial_below(p.n, SERIAL_BELOW_ROWS):  # a per-particle kernel: see integrator
            thermal_fields(h, p.material, self.params_table, p.T, self.k, self.c)

    def _solid_stress(self):
        """Elastic pressure (into ``p.p``), total and artificial stress of the solid rows."""
        p = self.particles
        with serial_below(self.n_solid, SERIAL_BELOW_ROWS):  # per-particle: see integrator
            elastic_stress(p.rho, self.S, p.T, self.solid, self.rho_free, self.T_free,
                           self.c2_solid, self.alpha_lin, self.eps_as, p.p, self.sig, self.R_as)

    def _solid_fast_rates(self, a, drho, dS, T):
        """The solid's own rates (solid-solid and clamp pairs, no melt, no gravity) at its
        current state with temperature ``T (n,) K``: a (n,dim), drho (n,), dS (n,dim,dim),
        solid rows (the fast part of multiple time stepping)."""
        from sph_server.solver.integrator import SERIAL_BELOW_PAIR_ROWS

        p = self.particles
        # small solids on one thread (threads write rows only: same result, less waiting)
        with serial_below(self.n_solid, SERIAL_BELOW_PAIR_ROWS):
            elastic_stress(p.rho, self.S, T, self.solid, self.rho_free, self.T_free,
                           self.c2_solid, self.alpha_lin, self.eps_as, p.p, self.sig, self.R_as)
            solid_rates(p.x, p.v, p.m, p.rho, self.S, self.sig, self.R_as, self.solid,
                        self.mobile, _EMPTY1, _EMPTY1, _EMPTY2, self.nbr_start, self.nbr_idx,
                        self.h, self.kernel, self.sigma, self.mu, self.c_solid,
                        self.alpha_solid, self.n_as, self.w_dp, self.c0, self.alpha, self.nu,
                        self.gravity, PAIRS_INTERNAL, a, drho, dS)

    def _evaluate(self, a, drho, dh, dS=_EMPTY3, fast=True):
        """Rates at the particles' current state into a (n,dim), drho (n,), dh (n,) and,
        for an elastic solid, dS (n,dim,dim).

        With solid substeps (``multirate``) the solid rows of ``a`` get only the slow force
        (the melt's reaction and gravity); ``fast`` then also evaluates the solid's own
        rates into ``a_fast``, ``drho_fast`` and ``dS`` (which are otherwise left alone:
        the substeps keep them)."""
        p = self.particles
        gh = self.ghosts
        if gh is not None:  # the ghosts' fields follow their sources (phase change, sources)
            gh.refresh(self._real, (self.mobile, self.heat_free))
        if self._T_each_eval:
            self._thermal(p.h)
        a[:] = 0.0  # every term adds (the melt's and conduction's kernels overwrite)
        drho[:] = 0.0
        if self.has_thermal:
            dh[:] = 0.0
        r = Rates(a, drho, dh if self.has_thermal else None, dS, fast)
        for term in self.terms:
            term.add_rates(self, r)
        if gh is not None:  # ghosts move and heat exactly as their mirrored sources
            gh.copy_vector(a)
            gh.copy_scalar(drho)
            if self.has_thermal:
                gh.copy_scalar(dh)

    # ------------------------------------------------------------------ time step
    @_with_ghost_rows
    def time_step_limits(self) -> dict:
        """Current dt limits, name -> s (see ``sph_server.solver.integrator``)."""
        sv = self.scene.solver
        lim = {}
        for term in self.terms:
            for name, dt in term.dt_limits(self).items():
                lim.setdefault(name, dt)  # "force": the melt's and the solid's are the same
        if sv.dt_max < math.inf:
            lim["dt_max"] = sv.dt_max
        return lim

    def _elastic_dt(self, vmax):
        """The solid's stable step cfl h / (c_p + |v|max) (s); vmax in m/s."""
        return self.scene.solver.cfl * self.h / (self.c_solid + vmax)

    def _motion_bound(self, dt):
        """Upper bound on any particle's displacement in a step of dt (m)."""
        vmax, amax = max_speed_accel(self.particles.v, self.a, self.moving)
        return dt * (vmax + 0.5 * dt * amax)

    @_with_ghost_rows
    def step(self, t_limit: float = math.inf) -> float:
        """Advance one step (not beyond ``t_limit``); returns the dt taken (s).

        A step whose state turns non-finite is undone and retried with half the dt, up
        to ``solver.max_retries`` times; then :class:`SolverError` names the field and
        the governing limit.
        """
        if self.particles.n != self._n_alloc:
            self._allocate()
            self._update_masks()
        if (self.nbr_start is None or self.nbr_start.shape[0] != self.particles.n + 1
                or math.isinf(self._disp_bound)
                or (self.ghosts is not None and self.ghosts.n_real != self._real.n)):
            # particles were added or deleted: the old list indexes rows that moved
            self._rebuild_neighbours()
            self._rates_valid = False
        if not self._rates_valid:
            self._evaluate(self.a, self.drho, self.dh, self.dS)
            self._rates_valid = True
        limits = self.time_step_limits()
        if self.multirate:  # the speed that set the solid's step, for its substep count
            self._vmax_step = max_speed_accel(self.particles.v, self.a, self.moving)[0]
        if not limits:
            limits["static"] = self.scene.end_time  # nothing evolves
        dt, governing = select_dt(limits)
        if self.t + dt >= t_limit * (1.0 - 1e-12) or t_limit - self.t < 1e-3 * dt:
            dt = t_limit - self.t
            governing = "schedule"
        if dt <= 0.0:
            raise SolverError(f"no time left to step: t = {self.t}, t_limit = {t_limit}")
        if dt < self.scene.solver.dt_min and governing != "schedule":
            raise SolverError(f"dt = {dt:.3e} s from limit '{governing}' is below "
                              f"solver.dt_min = {self.scene.solver.dt_min:.3e} s")
        if self._disp_bound + self._motion_bound(dt) > 0.5 * self.skin:
            self._rebuild_neighbours()
            self._evaluate(self.a, self.drho, self.dh, self.dS)  # same state, new order
        p = self.particles
        np.copyto(self.x0, p.x)
        np.copyto(self.v0, p.v)
        np.copyto(self.rho_0, p.rho)
        if self.has_thermal:
            np.copyto(self.h0, p.h)
        if self.elastic:
            np.copyto(self.S0, self.S)
        mr = self.multirate
        if mr:
            np.copyto(self.T_n, p.T)
            np.copyto(self.a_fast0, self.a_fast)
            np.copyto(self.drho_fast0, self.drho_fast)
            np.copyto(self.dS0, self.dS)
        sv = self.scene.solver
        for attempt in range(sv.max_retries + 1):
            self._trial_dt = dt  # readable by terms during the evaluation
            bound = self._motion_bound(dt)
            if mr:
                bound = max(bound, self._multirate_step(dt))
            else:
                predict(p.x, p.v, p.rho, p.h if self.has_thermal else _EMPTY1, self.a,
                        self.drho, self.dh, self.moving, self.heat_free, dt)
                if self.elastic:
                    predict_stress(self.S, self.dS, self.solid, dt)
                self._evaluate(self.a_new, self.drho_new, self.dh_new, self.dS_new)
                correct(p.v, p.rho, p.h if self.has_thermal else _EMPTY1, self.v0, self.rho_0,
                        self.h0, self.a, self.drho, self.dh, self.a_new, self.drho_new,
                        self.dh_new, self.moving, self.heat_free, dt)
                if self.elastic:
                    correct_stress(self.S, self.S0, self.dS, self.dS_new, self.solid, dt)
            bad = self._first_bad_field()
            past_skin = mr and bad is None and self._disp_bound + bound > 0.5 * self.skin
            if bad is None and not past_skin:
                break
            if not past_skin:
                self.stats.rejected_steps += 1
            np.copyto(p.x, self.x0)
            np.copyto(p.v, self.v0)
            np.copyto(p.rho, self.rho_0)
            if self.has_thermal:
                np.copyto(p.h, self.h0)
            if self.elastic:
                np.copyto(self.S, self.S0)
            if mr:
                np.copyto(self.a_fast, self.a_fast0)
                np.copyto(self.drho_fast, self.drho_fast0)
                np.copyto(self.dS, self.dS0)
                np.copyto(p.T, self.T_n)
            if past_skin:
                if self._disp_bound > 0.0:
                    # the solid's substeps moved it past what the list has left of its
                    # skin: take the same step again on a fresh list
                    self._rebuild_neighbours()
                    self._evaluate(self.a, self.drho, self.dh, self.dS)
                    return self.step(t_limit)
                # even a fresh list is too short for this step: halve it
                self.stats.rejected_steps += 1
                bad = ("x (solid substeps moved past half the neighbour skin)",
                       int(np.argmax(self.disp2)))
            if attempt == sv.max_retries:
                raise SolverError(
                    f"t = {self.t:.6e} s: field '{bad[0]}' became non-finite at particle "
                    f"{bad[1]} even with dt = {dt:.3e} s after {sv.max_retries} halvings "
                    f"(governing limit: '{governing}'); check c0, dx and the scene's forces")
            dt *= 0.5
        self.a, self.a_new = self.a_new, self.a
        self.drho, self.drho_new = self.drho_new, self.drho
        self.dh, self.dh_new = self.dh_new, self.dh
        if self.elastic and not mr:  # with substeps dS is the last substep's rate already
            self.dS, self.dS_new = self.dS_new, self.dS
        if self.has_thermal:
            self._thermal(p.h)
        self._disp_bound += bound
        self.t = t_limit if governing == "schedule" and attempt == 0 else self.t + dt
        self.dt = dt
        st = self.stats
        st.steps += 1
        if governing != "schedule":  # a step shortened to hit an output time says nothing
            st.smallest_dt = min(st.smallest_dt, dt)
        st.largest_dt = max(st.largest_dt, dt)
        st.governing[governing] = st.governing.get(governing, 0) + 1
        if mr:
            st.substep_steps += 1
            st.substeps_total += self._substeps_last
            st.substeps_max = max(st.substeps_max, self._substeps_last)
        return dt

    def _multirate_step(self, dt):
        """One melt step with the elastic solid in substeps; returns the solid's largest
        displacement in it (m).

        Multiple time stepping as in [Zhang21, sect. 3.3] (SPHinXsys): the solid's force
        splits into a slow part (the melt's reaction and gravity: ``a`` on solid rows),
        exchanged at the melt step, and a fast part (its own stress: ``a_fast``,
        ``drho_fast``, ``dS``) integrated in substeps:

        1. the melt and every enthalpy are predicted as in the single-rate step;
        2. ``k = ceil(dt / dt_solid)`` velocity-Verlet substeps of ``dt/k`` with the fast
           rates and the slow force held at ``a_slow^n``
           (:func:`~sph_server.solid.elastic_solid.solid_substep_predict`), at the temperature
           ``(T^n + T*^{n+1})/2`` (midpoint of the step);
        3. the melt is evaluated against the solid at its new position moving with its
           mean velocity over the step, ``(x^{n+1} - x^n)/dt`` (the time-averaged velocity
           of [Zhang21], which keeps the fast elastic ringing out of the melt's wall),
           giving the slow force at n+1;
        4. the melt is corrected; the solid's velocity gets
           ``dt/2 (a_slow^{n+1} - a_slow^n)``, so that over the step it took the
           trapezoid ``dt/2 (a_slow^n + a_slow^{n+1})`` of the slow force, as the melt.

        The melt takes ``dt/2 (a^n + a^{n+1})`` from the same pair forces whose reaction
        the solid takes in 2. and 4., and the fast forces are pairwise antisymmetric, so
        total momentum is conserved as in the single-rate step.  (Holding the slow force
        over the substeps, rather than the impulse split's half kicks [TBM92], keeps a
        steady load such as gravity from striking the solid twice every melt step: in
        the column test the kicks rang it and lengthened its mean shortening by 30 %.)
        """
        p = self.particles
        h = p.h if self.has_thermal else _EMPTY1
        solid = self.solid
        predict(p.x, p.v, p.rho, h, self.a, self.drho, self.dh, self.mobile,
                self.heat_free, dt)
        self._thermal(p.h)  # T*: the predicted temperature at n+1
        np.add(self.T_n, p.T, out=self.T_sub)
        self.T_sub *= 0.5
        k = max(1, math.ceil(dt / self._elastic_dt(self._vmax_step) * (1.0 - 1e-12)))
        dts = dt / k
        self.disp2[:] = 0.0
        disp2 = 0.0
        from sph_server.solver.integrator import SERIAL_BELOW_PAIR_ROWS

        with serial_below(self.n_solid, SERIAL_BELOW_PAIR_ROWS):  # as _solid_fast_rates
            for _ in range(k):
                solid_substep_predict(p.x, p.v, p.rho, self.S, self.a_fast, self.a,
                                      self.drho_fast, self.dS, solid, dts, self.v_sub0,
                                      self.rho_sub0, self.S_sub0, self.x0, self.disp2)
                self._solid_fast_rates(self.a_fast_new, self.drho_fast_new, self.dS_new,
                                       self.T_sub)
                solid_substep_correct(p.v, p.rho, self.S, self.v_sub0, self.rho_sub0,
                                      self.S_sub0, self.a_fast, self.drho_fast, self.dS,
                                      self.a_fast_new, self.drho_fast_new, self.dS_new, self.a,
                                      solid, dts)
                self.a_fast, self.a_fast_new = self.a_fast_new, self.a_fast
                self.drho_fast, self.drho_fast_new = self.drho_fast_new, self.drho_fast
                self.dS, self.dS_new = self.dS_new, self.dS
                disp2 = max(disp2, float(self.disp2.max()))
        self._substeps_last = k
        np.copyto(self.v_end, p.v)
        sel = solid.view(bool)
        p.v[sel] = (p.x[sel] - self.x0[sel]) / dt
        self._evaluate(self.a_new, self.drho_new, self.dh_new, fast=False)
        correct(p.v, p.rho, h, self.v0, self.rho_0, self.h0, self.a, self.drho, self.dh,
                self.a_new, self.drho_new, self.dh_new, self.mobile, self.heat_free, dt)
        solid_kick(p.v, self.v_end, self.a_new, self.a, solid, 0.5 * dt)
        return math.sqrt(disp2)

    def _first_bad_field(self):
        p = self.particles
        for name, arr in (("x", p.x), ("v", p.v), ("rho", p.rho),
                          ("h", p.h if self.has_thermal else _EMPTY1),
                          ("S", self.S.reshape(self.S.shape[0], self.dim * self.dim)
                           if self.elastic else _EMPTY1)):
            idx = first_nonfinite(arr.reshape(-1))
            if idx >= 0:
                return name, idx // (arr.shape[1] if arr.ndim == 2 else 1)
        return None

    def advance(self, t_limit: float = math.inf) -> float:
        """One step of the whole physics: :meth:`step` (predict, every term's rates, correct),
        then every term's ``book_step`` and ``after_step`` (phase change, deletion,
        redeposit, bookkeeping); returns the dt taken (s)."""
        dt = self.step(t_limit)
        for term in self.terms:
            term.book_step(self, dt)
        for term in self.terms:
            term.after_step(self)
        return dt

    def advance_to(self, t_end: float, stop=None) -> None:
        """:meth:`advance` until ``t == t_end`` exactly (the last step is shortened) or
        ``stop()`` says so after a step."""
        while self.t < t_end:
            self.advance(t_limit=t_end)
            if stop is not None and stop():
                break

    # ------------------------------------------------------------------ state
    @_with_ghost_rows
    def state(self) -> dict:
        """Everything needed to resume bit for bit (arrays and scalars;
        ``sph_server.solver.simulation_state``)."""
        return simulation_state(self)

    @classmethod
    def from_state(cls, scene, state: dict, stats: dict | None = None) -> "Simulation":
        """Rebuild a simulation from :meth:`state` (same scene physics)."""
        return restore_simulation(cls, scene, state, stats)
