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
  state with the thermal reference density, their momentum from ``w_norm = -p I + S`` with
  the artificial stress; the melt still sees the solid as (moving) Adami walls and the
  solid takes the reaction of that force, pair by pair, so momentum is conserved across
  the interface (``sph_server.solid.elastic_solid.solid_rates``); walls (kind 2) stay fixed and
  clamp the solid.  Melting (``PhaseChangeStep`` then ``refresh_masks``) turns a solid
  particle into fluid with S = 0 and Tait pressure; solidification makes a fluid particle
  solid, stress free at its current density and temperature.  The time step gets the
  ``"elastic"`` limit ``cfl h / (c_p + |v|max)``, ``c_p = sqrt((K + 2 mu (1 - 1/dim))/rho_s)``,
  and the ``"neighbour_skin"`` limit (:meth:`Simulation._skin_dt`: no moving particle past
  0.45 skin in a step, below the half skin the neighbour list allows).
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

import math

import numpy as np

from sph_server.solid.elastic_solid import (PAIRS_INTERNAL, SUPPORT_CODES, elastic_moduli, elastic_stress,
                                         solid_internal_rates_3d, solid_rates)
from sph_server.solid.total_lagrangian import (carry_deformation, tl_momentum, tl_momentum_3d, tl_reference,
                                              tl_stress, tl_stress_3d)
from sph_server.solver.arrays import _EMPTY1, _EMPTY2, _EMPTY3, ArraysMixin, _with_ghost_rows
from sph_server.solver.integrator import SERIAL_BELOW_ROWS, SolverError, serial_below
from sph_server.solver.step import StepMixin
from sph_server.base.kernels import SUPPORT_FACTOR, kernel_code, kernel_sigma, kernel_w
from sph_server.base.neighbours import build_cell_list, cell_order, isolated_reach
from sph_server.base.symmetry import full_body_images, ghosts_for_scene
from sph_server.base.scene_particles import particles_from_scene, scene_materials
from sph_server.solver.simulation_state import restore_simulation, simulation_state
from sph_server.solver.step_stats import SimulationStats  # noqa: F401  (re-exported)
from sph_server.terms import LegacyTerm, Rates, build_terms

# the scene's particles and material (tests import them from here by their former names)
_particles_from_scene, _scene_materials = particles_from_scene, scene_materials

#: ``[solver] solid_substeps = "auto"``: at most this many solid substeps per melt step
AUTO_SOLID_SUBSTEPS = 256


class Simulation(ArraysMixin, StepMixin):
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
        state), ``w_ref (n,) 1/m^dim`` (the artificial stress's W of its stress-free spacing:
        W(dx), or the spacing it froze at), ``K, mu`` (Pa) and ``c_solid`` (m/s, P-wave speed).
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
        self.w_norm = kernel_sigma(self.h, self.dim, self.kernel)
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
        #: ``[solver] neighbour_check``: "fastest" or "pairs" (:meth:`_list_expires`)
        self.neighbour_check = sv.neighbour_check
        #: ``[solver] reuse_rates``: the kept rates go on through a build, and a re-deposit of
        #: the heat sources replaces only their part (:meth:`_replace_heat_sources`)
        self.reuse_rates = sv.reuse_rates
        #: the heat sources changed since the rates were evaluated and only their part of the
        #: rates is to be replaced before the next step (``set_heat_source(keep_rates=True)``)
        self._heat_pending = False
        #: reuse_rates: the rates of the last evaluation just before the heat-source term
        #: (a, drho, dh, the array they were evaluated into, the build count), or None
        self._pre_heat = None
        self._x_ref = None  # "pairs": real positions at the build (n, dim), or None
        self._ref_far = None  # the build's gap of the rows it left empty (n,), m
        #: axes of the symmetry planes (int64), for the own-image pairs of the check
        self._ref_planes = np.array(self.ghosts.axes if self.ghosts is not None else (),
                                    dtype=np.int64)
        self._ref_offset = 0.0  # m, added to every displacement (a reference not at the build)
        self._ref_d = None  # scratch (n,) of the check
        #: "pairs": the fastest-particle bound since the sources' last follow (m) and the
        #: follows counted (:attr:`source_epoch`)
        self._follow_bound = 0.0
        self._follow_ticks = 0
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
            self.solid_support = SUPPORT_CODES[ph.solid_support]
            # mass scaling: inertial density s rho_s, and Pi_ij of the scaled material's rho c
            self.solid_inertia = sc.solver.solid_mass_scaling
            self.c_solid_av = self.c_solid * math.sqrt(self.solid_inertia)
            self.w_dp = kernel_w(self.dx, self.h, self.w_norm, self.kernel)
            self.n_solid = 0
        n_sub = sc.solver.solid_substeps
        #: most solid substeps per melt step (1: none, the solid's dt limits every step)
        self.substeps_cap = AUTO_SOLID_SUBSTEPS if n_sub == "auto" else int(n_sub)
        self.multirate = self.elastic and self.substeps_cap > 1
        #: ``[solver] solid_formulation = "total_lagrangian"``: the substeps' fast rates from
        #: ``sph_server.solid.total_lagrangian`` (reference pairs ``tl_ref``, F_prev, F_cur)
        self.tl = self.multirate and sc.solver.solid_formulation == "total_lagrangian"
        if self.tl:
            if self.ghosts is not None:
                from sph_server.base.scene import SceneError

                raise SceneError(f"{sc.path}: solver.solid_formulation = 'total_lagrangian' "
                                 "does not run with domain.symmetry yet")
            self.hourglass = sc.solver.solid_hourglass
            self.E_solid = mat.E
            # Kelvin-Voigt nu = alpha c h / (2 (dim + 2)) of the scaled material's c (as Pi)
            self.nu_solid = self.alpha_solid * self.c_solid_av * self.h / (2.0 * (self.dim + 2))
            self.tl_ref = None
            self._tl_builds = -1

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
        if fluid is not None:  # the melt's pair loop carries the conduction sum (fused)
            cond = by_kind.get("conduction")
            fluid.conduction = cond if cond is not None and cond.fused else None
        self._T_each_eval = self.has_thermal and any(t.reads_temperature for t in self.terms)
        #: index in ``terms`` of the heat-source term (kind ``laser_heating``), or None: the
        #: terms from there on are those a change of the heat sources can change
        self._heat_term = next((i for i, t in enumerate(self.terms) if t.kind == "laser_heating"),
                               None)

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

    def set_heat_source(self, q_source, keep_rates: bool = False) -> None:
        """Set the external heating ``q_source : (n,) float64 W/kg`` (held until changed).

        ``keep_rates`` (with ``[solver] reuse_rates``): the rates in hand stay and only the
        heat source's part of them is replaced before the next step
        (:meth:`_replace_heat_sources`), where they allow it; otherwise (and by default)
        every rate is evaluated again."""
        if not self.has_thermal:
            raise SolverError("external heating needs a thermal state: give the scene a material")
        q = np.asarray(q_source, dtype=np.float64)
        if q.shape != (self.particles.n,):
            raise ValueError(f"q_source must have shape ({self.particles.n},), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError("q_source contains non-finite values")
        self.particles.q_source[:] = q
        self.heat_source_on = True
        if keep_rates and self._can_replace_heat_sources():
            self._heat_pending = True
        else:
            self._rates_valid = False

    @_with_ghost_rows
    def refresh(self) -> None:
        """Call after changing particle fields by hand (h, x, v, rho, phase, kind, ...):
        masks, temperatures and the rates are recomputed before the next step."""
        self._allocate()
        self._update_masks()
        self._geometry_valid = False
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
                     "join_pending", "w_ref", "a_fast", "drho_fast", "F_prev", "F_cur",
                     "tl_in_ref"):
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
        for term in self.terms:
            term.before_rebuild(self)
        if self.ghosts is not None:
            self._clear_ghosts()
            if self.reuse_rates:
                self._fold_back_rates()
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
        if self.neighbour_check == "pairs":
            self._set_reference()
        else:
            self._x_ref = None
        self.stats.neighbour_builds += 1
        self._update_masks()
        self._geometry_valid = False  # conduction geometry: every row on the new list

    def _fold_back_rates(self):
        """``reuse_rates``: before ``SymmetryGhosts.fold_back`` reflects the real particles
        that drifted across a plane (x_a, v_a negated), negate a_a of those rows too: the
        reflected particle's neighbourhood is the mirror image of the one its rates were
        evaluated in (the full body is symmetric), so its rates are the mirrored ones
        (drho, dh are scalars: unchanged)."""
        a = getattr(self, "a", None)
        n = self._real.n
        if a is None or a.shape[0] < n:
            return
        x = self._real.x
        for ax in self.ghosts.axes:
            crossed = np.flatnonzero(x[:n, ax] < 0.0)
            if crossed.size:
                a[crossed, ax] = -a[crossed, ax]

    def _mirror_rates(self):
        """The symmetry ghosts' rows of the rates in hand from their sources' (as every
        evaluation ends: ``_evaluate``), after a build that rebuilt the ghost set."""
        gh = self.ghosts
        if gh is None:
            return
        gh.copy_vector(self.a)
        gh.copy_scalar(self.drho)
        if self.has_thermal:
            gh.copy_scalar(self.dh)

    @property
    def source_epoch(self) -> int:
        """When the laser's heat sources follow the matter (``coupling.source_follow =
        "beam"``, ``LaserHeating.after_step``: a re-deposit whenever this changed): with
        ``neighbour_check = "fastest"`` the neighbour builds, as before; with ``"pairs"`` a
        count that moves on at the old build cadence — when the fastest-particle bound since
        the last one would pass half the skin (``StepMixin.step``) — so that rarer builds
        do not make the sources follow less often."""
        if self.neighbour_check == "fastest":
            return self.stats.neighbour_builds
        return self._follow_ticks

    def _set_reference(self):
        """After a build (``neighbour_check = "pairs"``): the real positions and, for the rows
        the build left empty, their gap ``D_i - 2h`` to the nearest particle of the full
        body (``sph_server.base.neighbours.isolated_reach``)."""
        real = self._real
        n = real.n
        self._x_ref = np.array(real.x[:n])
        self._ref_far = np.full(n, -1.0)
        empty = np.flatnonzero(self.nbr_start[1:n + 1] == self.nbr_start[:n])
        if empty.size:
            x_full = (self._x_ref if self.ghosts is None
                      else full_body_images(self._x_ref, self.ghosts.axes))
            isolated_reach(x_full, empty.astype(np.int64), n, self.support, self._ref_far)
        self._ref_offset = 0.0

    def _reference_from_bound(self):
        """A reference for ``"pairs"`` where the build's positions are not known (a resume
        from a checkpoint written with ``"fastest"``, or the check switched between builds):
        the positions now, every displacement raised by the fastest-particle bound since the
        build (``_disp_bound``), no row held to its own gap."""
        real = self._real
        n = real.n
        self._x_ref = np.array(real.x[:n])
        self._ref_far = np.full(n, -1.0)
        self._ref_offset = self._disp_bound

    # ------------------------------------------------------------------ rates
    def _thermal(self, h):
        from sph_server.heat.heat_conduction import thermal_fields

        p = self.particles
        with serial_below(p.n, SERIAL_BELOW_ROWS):  # a per-particle kernel: see integrator
            thermal_fields(h, p.material, self.params_table, p.T, self.k, self.c)

    def _solid_stress(self):
        """Elastic pressure (into ``p.p``), total and artificial stress of the solid rows."""
        p = self.particles
        if self.tl:  # the TL stress at the particles' T (p, S, rho; F_cur, Q)
            with serial_below(self.n_solid, SERIAL_BELOW_ROWS):
                self._tl_stress(p.T)
            return
        with serial_below(self.n_solid, SERIAL_BELOW_ROWS):  # per-particle: see integrator
            elastic_stress(p.rho, self.S, p.T, self.solid, self.rho_free, self.T_free,
                           self.c2_solid, self.alpha_lin, self.eps_as, p.p, self.sig, self.R_as)

    def _tl_stress(self, T):
        """TL deformation gradient and stresses of the solid rows at temperature T (n,) K."""
        p = self.particles
        if self.tl_ref is None:  # rows reordered or added since (no mask update yet)
            self._tl_update_reference()
        ref = self.tl_ref
        stress = tl_stress_3d if self.dim == 3 else tl_stress  # 3D: the same in scalars
        stress(self.solid, ref["isolated"], p.x, p.v, T, p.m, self.rho_free, self.T_free,
               self.F_prev, ref["start"], ref["idx"], ref["g_own"], self.K, self.mu,
               self.alpha_lin, self.nu_solid, self.F_cur, self.tl_Fr, self.tl_Q, p.p, self.S,
               p.rho)

    def _tl_update_reference(self, restored=None):
        """A new TL reference at the current configuration (``sph_server.solid.total_lagrangian``):
        ``F_prev = F_cur`` on rows of the old reference that stay solid, I on new solid rows.
        ``restored``: ``(x, rho, F_prev, F_cur)`` of a checkpoint's reference instead (the
        resume then continues bit for bit)."""
        p = self.particles
        if restored is None:
            carry_deformation(self.tl_in_ref, self.solid, self.F_cur, self.F_prev)
            x_ref, rho_ref = p.x.copy(), p.rho.copy()
        else:
            x_ref, rho_ref = (np.array(a, dtype=np.float64) for a in restored[:2])
            self.F_prev[:] = restored[2]
        (start, idx, X, g_own, g_mir, hg, wall_start, wall_idx,
         isolated) = tl_reference(self.solid, self.fixed.view(np.int8), x_ref, p.m, rho_ref,
                                  self.nbr_start, self.nbr_idx, self.h, self.w_norm,
                                  self.kernel, self.solid_support == SUPPORT_CODES["clamp"],
                                  self.E_solid, self.hourglass)
        self.tl_ref = {"start": start, "idx": idx, "X": X, "g_own": g_own, "g_mir": g_mir,
                       "hg": hg, "wall_start": wall_start, "wall_idx": wall_idx,
                       "isolated": isolated, "x": x_ref, "rho": rho_ref}
        np.copyto(self.tl_in_ref, self.solid)
        sel = self.solid.view(bool)
        if restored is None:
            self.F_cur[sel] = self.F_prev[sel]  # F at the reference itself
        else:
            self.F_cur[:] = restored[3]
        self._tl_builds = self.stats.neighbour_builds
        self.stats.tl_references = getattr(self.stats, "tl_references", 0) + 1

    def _solid_fast_rates(self, a, drho, dS, T):
        """The solid's own rates (solid-solid and clamp pairs, no melt, no gravity) at its
        current state with temperature ``T (n,) K``: a (n,dim), drho (n,), dS (n,dim,dim),
        solid rows (the fast part of multiple time stepping)."""
        from sph_server.solver.integrator import SERIAL_BELOW_PAIR_ROWS

        p = self.particles
        # small solids on one thread (threads write rows only: same result, less waiting)
        with serial_below(self.n_solid, SERIAL_BELOW_PAIR_ROWS):
            if self.tl:
                self._tl_stress(T)
                ref = self.tl_ref
                momentum = tl_momentum_3d if self.dim == 3 else tl_momentum
                momentum(self.solid, ref["isolated"], p.x, p.m, self.tl_Fr, self.tl_Q,
                         ref["start"], ref["idx"], ref["X"], ref["g_own"], ref["g_mir"],
                         ref["hg"], ref["wall_start"], ref["wall_idx"], self.h, self.w_norm,
                         self.kernel, self.w_dp, self.c2_solid, p.rho,
                         1.0 / self.solid_inertia, a)
                return
            elastic_stress(p.rho, self.S, T, self.solid, self.rho_free, self.T_free,
                           self.c2_solid, self.alpha_lin, self.eps_as, p.p, self.sig, self.R_as)
            if self.dim == 3:  # the same arithmetic, the sums in scalars (bit for bit)
                solid_internal_rates_3d(p.x, p.v, p.m, p.rho, self.S, self.sig, self.R_as,
                                        self.solid, self.mobile, self.nbr_start, self.nbr_idx,
                                        self.h, self.kernel, self.w_norm, self.mu,
                                        self.c_solid_av, self.alpha_solid, self.n_as, self.w_dp,
                                        self.w_ref, 1.0 / self.solid_inertia, self.solid_support,
                                        self.c2_solid, self.sig_over_rho2, a, drho, dS)
                return
            solid_rates(p.x, p.v, p.m, p.rho, self.S, self.sig, self.R_as, self.solid,
                        self.mobile, _EMPTY1, _EMPTY1, _EMPTY2, self.nbr_start, self.nbr_idx,
                        self.h, self.kernel, self.w_norm, self.mu, self.c_solid_av,
                        self.alpha_solid, self.n_as, self.w_dp, self.w_ref, self.c0, self.alpha,
                        self.nu, self.gravity, 1.0 / self.solid_inertia, PAIRS_INTERNAL,
                        self.solid_support, self.c2_solid, a, drho, dS)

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
        keep = self._heat_term if self.reuse_rates and self.has_thermal else None
        for i, term in enumerate(self.terms):
            if i == keep:
                self._keep_pre_heat(a, drho, dh)
            term.add_rates(self, r)
        if gh is not None:  # ghosts move and heat exactly as their mirrored sources
            gh.copy_vector(a)
            gh.copy_scalar(drho)
            if self.has_thermal:
                gh.copy_scalar(dh)

    def _keep_pre_heat(self, a, drho, dh):
        """``reuse_rates``: keep the rates as they stand before the heat-source term adds
        (for :meth:`_replace_heat_sources`), with the array they are evaluated into."""
        pre = self._pre_heat
        if pre is None or pre["a"].shape != a.shape:
            pre = self._pre_heat = {"a": np.empty_like(a), "drho": np.empty_like(drho),
                                    "dh": np.empty_like(dh)}
        np.copyto(pre["a"], a)
        np.copyto(pre["drho"], drho)
        np.copyto(pre["dh"], dh)
        pre["into"] = a
        pre["builds"] = self.stats.neighbour_builds

    def _can_replace_heat_sources(self) -> bool:
        """The rates in hand are valid and were evaluated (into ``self.a``, at this build and
        row order) with the state before the heat-source term kept."""
        pre = self._pre_heat
        return (self.reuse_rates and self._rates_valid and pre is not None
                and pre["into"] is self.a and pre["a"].shape == self.a.shape
                and pre["builds"] == self.stats.neighbour_builds)

    @_with_ghost_rows
    def _replace_heat_sources(self):
        """The rates after a change of the heat sources alone (``reuse_rates``): the rates
        kept before the heat-source term at the last evaluation (:meth:`_keep_pre_heat`), then
        the heat-source term and every term after it in the evaluation order again
        (``Term.replay_rates``: the recoil reads dh, so it is evaluated again; surface tension
        reads neither q nor dh and adds its last acceleration), the ghosts' rows mirrored —
        an evaluation of the terms from the heat source on, on the kept part of the others.

        At the state of the last evaluation this is that evaluation with the new sources bit
        for bit (the same additions in the same order; ``tests/sph/test_reuse_rates.py``).
        In a run the state has moved on from the predicted state of the last evaluation to
        the corrected one (v, rho, h): the heat source is added to the kept rates of the
        predicted state, and the recoil is evaluated from that dh at the corrected h."""
        if not self._can_replace_heat_sources():
            self._evaluate(self.a, self.drho, self.dh, self.dS)
            return
        p = self.particles
        gh = self.ghosts
        if gh is not None:
            gh.refresh(self._real, (self.mobile, self.heat_free))
        if self._T_each_eval:
            self._thermal(p.h)
        pre = self._pre_heat
        a, drho, dh = self.a, self.drho, self.dh
        np.copyto(a, pre["a"])
        np.copyto(drho, pre["drho"])
        np.copyto(dh, pre["dh"])
        r = Rates(a, drho, dh, self.dS, True)
        for term in self.terms[self._heat_term:]:
            term.replay_rates(self, r)
        if gh is not None:
            gh.copy_vector(a)
            gh.copy_scalar(drho)
            gh.copy_scalar(dh)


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
