"""The tables of a scene file, one frozen dataclass each: ``[physics]``, ``[fluid]``, ``[solver]``,
``[output]``, ``[laser]``, ``[coupling]`` and ``[domain]`` (``[[box]]`` is in
:mod:`sph_server.base.scene_boxes`). Every key has one default and its documentation on its
dataclass; ``validate(err)`` refuses an impossible value, naming the key. The loader that fills
them strictly from TOML is :mod:`sph_server.base.scene`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sph_server.base.kernels import KERNEL_CODES

#: ``[solver] conduction`` choices (see SolverConfig)
CONDUCTION_METHODS = ("corrected", "mirror", "cleary_monaghan")
#: ``[solver] neighbour_check`` choices (see SolverConfig)
NEIGHBOUR_CHECKS = ("fastest", "pairs")


@dataclass(frozen=True)
class PhysicsConfig:
    """``[physics]``: which terms run. A term that is off is never called.

    fluid : bool — WCSPH melt flow (continuity + momentum + walls). Default true.
    heat_conduction : bool — Cleary & Monaghan conduction on enthalpy (the boundary treatment
        is ``[solver] conduction``). Default false.
    gravity : bool — g along -e_{dim-1}. Default true.
    artificial_viscosity : bool — Monaghan's Pi_ij (coefficient fluid.alpha). Default true.
    laminar_viscosity : bool — Morris' laminar term (fluid.nu). Default false.
    delta_sph : bool — Molteni-Colagrossi density diffusion (fluid.delta). Default false.
    no_slip_walls : bool — Adami no-slip (else free-slip) in the viscous terms. Default false.
    phase_change : bool — melting, solidification, evaporation with deletion (paper §2.1).
    recoil : bool — recoil pressure on evaporating surface particles (paper §2.2).
    recoil_mode : str — "increment" (default, Δt-consistent Q_s) or "eq4" (paper eq. 4).
    recoil_area : str — A of paper eqs. 2 and 5, and the area the recoil pressure acts on
        (``sph_server.surface.recoil_pressure``): "particle" (default, A = dx^(dim-1), the surface
        patch one particle stands for: the local vapour flux) or "spot" (A = π r_spot², the
        paper's "area of the laser spot at the surface"; needs ``[laser]``).
    recoil_reach_m : float, m — optional: how far the recoil force of an evaporating particle
        reaches (``sph_server.surface.recoil_spreading``), with ``recoil_area = "particle"``
        only: F_i is spread over the facing surface particles within recoil_reach_m, weighted
        by W(r, recoil_reach_m / 2), a patch of fixed size at every dx. Default: none — within
        the kernel's 2h, weighted by W(r, h) (a patch that shrinks with dx).
    evaporation : str — how a particle in the evaporation range loses its vapour
        (``sph_server.heat.phase_change``): "mass_flux" (default: after every step the vapour
        mass m (h − h_ev0)/H_v, the Chen–Wang mass flux Q_s/H_v integrated over the step,
        leaves the particle with the enthalpy h_ev0 + H_v; the particle is deleted when
        its volume is below 5 % of its initial one or its enthalpy is past h_ev0 + H_v) or
        "enthalpy" (the paper's §2.1 as written: the particle keeps its mass and is deleted
        once it has taken up all of H_v).
    surface_tension : bool — CSF curvature force with σ(T).
    marangoni : bool — thermocapillary force along the surface (needs surface_tension).
    ambient_pressure : float, Pa — p_a of eqs. 3 and 5. Default 101325.
    solid : str — what solid particles (kind 0, phase solid) do. "rigid" (default): they
        stay fixed, act as Adami walls for the melt and only conduct heat — the cheaper
        choice when stress does not matter. "elastic": they move as a thermo-elastic SPH
        solid (``sph_server.solid.elastic_solid``: Hooke with the Jaumann rate, thermal strain
        alpha_lin (T - T_free) from the state where each particle became solid — the start
        or its solidification — and the artificial stress); the melt sees them as moving
        Adami walls and they take the reaction; walls (kind 2) stay fixed; a particle that
        melts becomes fluid with S = 0. Needs a material (E, nu, alpha_lin, rho_s).
    solid_T_ref : float, K — optional: the solid boxes' lattice (at their density, rho_s
        by default) is stress free at this temperature, so a box that starts at another
        temperature expands or shrinks at once (thermal strain alpha_lin (T - solid_T_ref)).
        Default: none — every solid box starts stress free at its own temperature.
    solid_artificial_stress : float — eps of the artificial stress against the tensile
        instability [GMS01 sect. 4]; 0 switches it off. Default 0.3.
    solid_viscosity : float — Monaghan's alpha for solid-solid pairs (with the elastic wave
        speed). Default 0.5.
    solid_support : str — what the walls (kind 2) are to an elastic solid
        (``sph_server.solid.elastic_solid``): "clamp" (default: the solid's face on a wall is
        bonded to it, a mirror of each solid particle held at the wall's velocity) or
        "contact" (frictionless penalty contact as in SPHinXsys: the solid may slide along
        its support and lift off it; its face there is a free surface otherwise).
    """

    fluid: bool = True
    heat_conduction: bool = False
    gravity: bool = True
    artificial_viscosity: bool = True
    laminar_viscosity: bool = False
    delta_sph: bool = False
    no_slip_walls: bool = False
    phase_change: bool = False
    recoil: bool = False
    recoil_mode: str = "increment"
    recoil_area: str = "particle"
    recoil_reach_m: float | None = None
    evaporation: str = "mass_flux"
    surface_tension: bool = False
    marangoni: bool = False
    ambient_pressure: float = 101325.0
    solid: str = "rigid"
    solid_T_ref: float | None = None
    solid_artificial_stress: float = 0.3
    solid_viscosity: float = 0.5
    solid_support: str = "clamp"

    def validate(self, err):
        if self.solid not in ("rigid", "elastic"):
            err("solid", f"must be 'rigid' or 'elastic', got {self.solid!r}")
        if self.solid_support not in ("clamp", "contact"):
            err("solid_support", f"must be 'clamp' or 'contact', got {self.solid_support!r}")
        if self.solid_T_ref is not None and not (self.solid_T_ref > 0
                                                 and math.isfinite(self.solid_T_ref)):
            err("solid_T_ref", f"must be > 0 K and finite, got {self.solid_T_ref}")
        for key in ("solid_artificial_stress", "solid_viscosity"):
            val = getattr(self, key)
            if not (val >= 0 and math.isfinite(val)):
                err(key, f"must be >= 0 and finite, got {val}")
        if self.recoil_mode not in ("increment", "eq4"):
            err("recoil_mode", f"must be 'increment' or 'eq4', got {self.recoil_mode!r}")
        if self.recoil_area not in ("particle", "spot"):
            err("recoil_area", f"must be 'particle' or 'spot', got {self.recoil_area!r}")
        if self.recoil_reach_m is not None:
            if not (self.recoil_reach_m > 0 and math.isfinite(self.recoil_reach_m)):
                err("recoil_reach_m", f"must be > 0 m and finite, got {self.recoil_reach_m}")
            if self.recoil_area != "particle":
                err("recoil_reach_m", f"applies to recoil_area = 'particle' only, got "
                                      f"recoil_area = {self.recoil_area!r}")
        if self.evaporation not in ("mass_flux", "enthalpy"):
            err("evaporation", f"must be 'mass_flux' or 'enthalpy', got {self.evaporation!r}")
        if self.recoil and not self.phase_change:
            err("recoil", "needs physics.phase_change = true (evaporation drives the recoil)")
        if self.marangoni and not self.surface_tension:
            err("marangoni", "needs physics.surface_tension = true")
        if not (self.ambient_pressure >= 0 and math.isfinite(self.ambient_pressure)):
            err("ambient_pressure", f"must be >= 0 Pa, got {self.ambient_pressure}")


@dataclass(frozen=True)
class FluidConfig:
    """``[fluid]``: weakly compressible melt.

    rho0 : float, kg/m^3 — reference density; default: the material's rho_l.
    c0 : float, m/s — artificial sound speed (>= 10 |v|_max for ~1 % compressibility).
    gamma : float — Tait exponent. Default 7.
    alpha : float — artificial viscosity coefficient. Default 0.1.
    nu : float, m^2/s — kinematic viscosity; default: the material's mu_l / rho_l.
    delta : float — delta-SPH coefficient. Default 0.1.
    background_pressure : float, Pa — p_bg in the EOS. Default 0.
    g : float, m/s^2 — gravity magnitude. Default 9.81.
    density_limits : [lo, hi] — valid density range of a moving particle as fractions of
        rho0, ``0 <= lo < 1 < hi``. In a run with exchanges (a weld) a particle whose
        integrated density leaves ``[lo rho0, hi rho0]`` is taken out and booked as ejected
        (mass and m h), as DualSPHysics does with ``RhopOutMin``/``RhopOutMax``
        (``sph_server.heat.ejection.EjectionLimit``). Default [0.7, 1.3], DualSPHysics'
        700 / 1300 kg/m³ for water; a wide range such as [0, 1e9] keeps every particle (one
        that reaches rho <= 0 then stops the run).
    """

    rho0: float | None = None
    c0: float | None = None
    gamma: float = 7.0
    alpha: float = 0.1
    nu: float | None = None
    delta: float = 0.1
    background_pressure: float = 0.0
    g: float = 9.81
    density_limits: tuple[float, ...] = (0.7, 1.3)

    def validate(self, err):
        lim = self.density_limits
        if len(lim) != 2:
            err("density_limits", f"must be [lo, hi] (fractions of rho0), got {list(lim)}")
        elif not 0.0 <= lim[0] < 1.0 < lim[1]:
            err("density_limits", f"must satisfy 0 <= lo < 1 < hi, got {list(lim)}")
        for key in ("rho0", "c0", "gamma", "nu"):
            val = getattr(self, key)
            if val is not None and not val > 0:
                err(key, f"must be > 0, got {val}")
        for key in ("alpha", "delta", "g"):
            if getattr(self, key) < 0:
                err(key, f"must be >= 0, got {getattr(self, key)}")


@dataclass(frozen=True)
class SolverConfig:
    """``[solver]``: discretisation and time stepping.

    dx : float, m — particle spacing (required).
    h_over_dx : float — smoothing length h = h_over_dx dx. Default 1.3.
    kernel : str — "wendland_c2" (default) or "cubic_spline".
    cfl : float — acoustic dt <= cfl h/(c0 + |v|max). Default 0.25.
    force_factor : float — dt <= force_factor sqrt(h/|a|max). Default 0.25.
    viscous_factor : float — dt <= viscous_factor h^2/nu. Default 0.125.
    diffusion_factor : float — dt <= diffusion_factor h^2/alpha_max. Default 0.1.
    dt_max : float, s — upper bound on dt. Default: none (inf).
    dt_min : float, s — a step that needs a smaller dt stops the run. Default 0.
    skin_factor : float — neighbour-list skin = skin_factor * 2h. Default 0.1.
    neighbour_check : str — when the neighbour list (radius 2h + skin) is rebuilt
        (``sph_server.solver.step.StepMixin._list_expires``): ``"fastest"`` (default) when the
        sum over the steps since the build of the fastest particle's displacement bound
        ``dt (|v|max + dt/2 |a|max)`` would pass half the skin; ``"pairs"`` when the two
        largest displacements of single particles since the build (their own positions;
        a particle's pairs with its own mirror images checked by their distance, spatter
        with an empty row held to its own gap) could sum to more than the skin (the Verlet
        criterion,
        ``sph_server.base.neighbours.pair_closing_bound``): fewer builds, the same pairs
        within 2h; the heat sources (``source_follow = "beam"``) still follow the matter at
        the old cadence, without a build (``Simulation.source_epoch``); results move by the
        builds' other timing (summation order).
    reuse_rates : bool — fewer rate evaluations (``sph_server.solver.step.StepMixin.step``).
        false (default): after a neighbour build the rates are evaluated again at the
        state then (the corrected state of the step before, in the new row order), and after
        the laser's heat sources are re-deposited (``LaserHeating.after_step``) every rate is
        evaluated again at the next step.  true: the rates kept from the step's own
        evaluation (velocity Verlet's rates at n+1, at the predicted state) go on through the
        build's reordering (the symmetry ghosts' rows their sources' mirrored, a particle
        folded back across a plane with its acceleration mirrored), and after a re-deposit
        only the heat source's part of dh and the terms after it in the evaluation order
        that read dh (recoil) are replaced
        (``sph_server.solver.simulation.Simulation._replace_heat_sources``); the sources of
        a new exchange window still start with a full evaluation.  At one state both give
        a fresh evaluation's rates to round-off; in a run the steps after a build or a
        re-deposit then start from the predicted state's rates as every other step does,
        so results move (``benchmarks/README.md``, "fewer evaluations").  Not with an
        elastic solid (refused).
    max_retries : int — halvings of dt for a non-finite step before giving up. Default 6.
    memory_limit_GB : float, GB — a scene whose estimated memory (particles from the boxes
        and dx, times ``BYTES_PER_PARTICLE`` measured per dimension) exceeds this is refused
        at load time, before anything is allocated. Default 16; raise it on a bigger machine.
    heating_fraction : float — heating limit of a scene with a laser or phase change: no
        particle's enthalpy may change by more than this fraction of min(H_f, 100 K c_s) in
        one step, dt <= heating_fraction min(H_f, 100 K c_s) / |dh/dt|max
        (``sph_server.heat.phase_change.HeatingLimit``). Default 0.1; its error against the
        fraction is measured in docs/work_precision.md. In (0, 1].
    conduction : str — the heat-conduction sum (``sph_server.heat.heat_conduction``):
        ``"corrected"`` (default): Cleary & Monaghan with mirror-image terms at free
        (insulated) surfaces, so the surface layers conduct as the bulk does,
        fixed-temperature particles showing the free field extrapolated through their held
        value (``sph_server.fluid.boundary.wall_temperatures``) instead of that value, and each
        pair normalised by the particles' second kernel moment (+2.1 % conductance in a
        lattice bulk at h = 1.3 dx, where [CM99] is 2.1 % low);
        ``"mirror"``: the same without the normalisation (the bulk is [CM99] bit for bit);
        ``"cleary_monaghan"``: the plain truncated sum of [CM99] eq. 4.5 (the solver before
        issue 13), kept for comparison.
    solid_substeps : int or "auto" — multiple time stepping of an elastic solid
        (``[physics] solid = "elastic"``; ignored for a rigid one): the solid's stress and
        motion advance in up to this many substeps of its own stable step inside each
        melt step, the melt-solid forces being exchanged at the melt step
        (``sph_server.solver.simulation.Simulation._multirate_step``).  1 (default): no substeps,
        the solid's elastic wave limits every step.  "auto": up to 256, so that the melt's
        own limits set dt.  The substeps taken are in ``summary.json``'s
        ``stability.solid_substeps`` (max, mean).
    solid_formulation : str — the elastic solid's substep (with ``solid_substeps`` > 1 or
        "auto"): "updated" (default: the rate form of ``sph_server.solid.elastic_solid``,
        velocity gradient, Jaumann rate, continuity, artificial stress) or
        "total_lagrangian" (``sph_server.solid.total_lagrangian``: deformation gradient of a
        reference configuration updated at every neighbour build and phase change, St
        Venant-Kirchhoff stress with the thermal strain, Kelvin-Voigt damping from
        ``[physics] solid_viscosity``, hourglass control; a cheaper pair loop).  Needs
        substeps (refused with ``solid_substeps = 1``); not with ``[domain] symmetry`` yet
        (refused when the simulation is built).  Experimental: it broke on the tiny weld to
        120 µs (solidifying spatter; ``docs/results.md``, issue 17 ninth pass).
    solid_hourglass : float — gamma >= 0 of the total-Lagrangian hourglass control
        [Ganzenmueller15] (read with ``solid_formulation = "total_lagrangian"`` only).
        Default 0.1.
    solid_mass_scaling : float — inertia scaling s > 0 of an elastic solid (default 1: the
        exact dynamics): its inertial density is s rho_s, its waves sqrt(s) slower, its
        statics unchanged (``sph_server.solid.elastic_solid``; ``stability.solid_mass_scaling``).
    solid_conduction_tolerance : float — tau in [0, 0.25]: the heat conduction of an elastic
        solid (``[physics] solid = "elastic"``) sees each solid particle at a lagged position
        and density, which follow the particle only once it has moved more than tau dx or
        its density changed by more than tau rho since they last did
        (``sph_server.heat.conduction_cache.follow_lagged``); the conduction geometry
        (pairs, surface planes, normalisation) of the rows whose support kept its lagged
        state is then reused as for a rigid plate.  The admitted error is O(tau) relative in
        each pair's weight (formula there); the sum stays pairwise antisymmetric.  0
        (default): the exact positions, today's arithmetic bit for bit.
    solid_conduction_density_tolerance : float or None — the density's share of the above,
        in (0, 0.25]: the lagged density follows once it is off by more than this fraction
        (a heated solid's density falls by ~5 % towards the melting point, while it moves by
        a few hundredths of dx).  None (default): tau itself.  Measured: the tiny spot
        weld's elastic plate at tau = 0.05 ends elsewhere with this at 0.05 (top layer
        ~100 um up) and within the ray-seed spread of tau = 0 with it at 0.005
        (docs/results.md, issue 17, ninth pass).
    """

    dx: float | None = None
    h_over_dx: float = 1.3
    kernel: str = "wendland_c2"
    cfl: float = 0.25
    force_factor: float = 0.25
    viscous_factor: float = 0.125
    diffusion_factor: float = 0.1
    dt_max: float = math.inf
    dt_min: float = 0.0
    skin_factor: float = 0.1
    neighbour_check: str = "fastest"
    reuse_rates: bool = False
    max_retries: int = 6
    memory_limit_GB: float = 16.0
    heating_fraction: float = 0.1
    conduction: str = "corrected"
    solid_substeps: int | str = 1
    solid_mass_scaling: float = 1.0
    solid_formulation: str = "updated"
    solid_hourglass: float = 0.1
    solid_conduction_tolerance: float = 0.0
    solid_conduction_density_tolerance: float | None = None

    def validate(self, err):
        if self.dx is None:
            err("dx", "is required (the particle spacing, m)")
        if not self.dx > 0:
            err("dx", f"must be > 0 m, got {self.dx}")
        if not 0.5 <= self.h_over_dx <= 4.0:
            err("h_over_dx", f"must be in [0.5, 4], got {self.h_over_dx}")
        if self.kernel not in KERNEL_CODES:
            err("kernel", f"must be one of {sorted(KERNEL_CODES)}, got {self.kernel!r}")
        for key in ("cfl", "force_factor", "viscous_factor", "diffusion_factor", "dt_max"):
            if not getattr(self, key) > 0:
                err(key, f"must be > 0, got {getattr(self, key)}")
        if self.dt_min < 0 or self.dt_min >= self.dt_max:
            err("dt_min", f"must be >= 0 and < dt_max, got {self.dt_min}")
        if not 0 <= self.skin_factor <= 1:
            err("skin_factor", f"must be in [0, 1], got {self.skin_factor}")
        if self.neighbour_check not in NEIGHBOUR_CHECKS:
            err("neighbour_check", f"must be one of {list(NEIGHBOUR_CHECKS)}, got "
                f"{self.neighbour_check!r}")
        if not 0 <= self.max_retries <= 60:
            err("max_retries", f"must be in [0, 60], got {self.max_retries}")
        if not self.memory_limit_GB > 0:
            err("memory_limit_GB", f"must be > 0 GB, got {self.memory_limit_GB}")
        if not 0 < self.heating_fraction <= 1:
            err("heating_fraction", f"must be in (0, 1], got {self.heating_fraction}")
        if self.conduction not in CONDUCTION_METHODS:
            err("conduction", f"must be one of {list(CONDUCTION_METHODS)}, got "
                f"{self.conduction!r}")
        sub = self.solid_substeps
        if sub != "auto" and not (isinstance(sub, int) and sub >= 1):
            err("solid_substeps", f"must be an integer >= 1 or \"auto\", got {sub!r}")
        if self.solid_formulation not in ("updated", "total_lagrangian"):
            err("solid_formulation", f"must be 'updated' or 'total_lagrangian', got "
                f"{self.solid_formulation!r}")
        if self.solid_formulation == "total_lagrangian" and sub == 1:
            err("solid_formulation", "'total_lagrangian' is a substep: it needs "
                "solid_substeps > 1 or \"auto\"")
        if not (self.solid_hourglass >= 0 and math.isfinite(self.solid_hourglass)):
            err("solid_hourglass", f"must be >= 0 and finite, got {self.solid_hourglass}")
        if not self.solid_mass_scaling > 0:
            err("solid_mass_scaling", f"must be > 0 (1: no scaling), got {self.solid_mass_scaling}")
        tol = self.solid_conduction_tolerance
        if not 0.0 <= tol <= 0.25:
            err("solid_conduction_tolerance", f"must be in [0, 0.25] (a fraction of dx; 0: off), "
                f"got {tol}")
        tol_rho = self.solid_conduction_density_tolerance
        if tol_rho is not None:
            if not 0.0 < tol_rho <= 0.25:
                err("solid_conduction_density_tolerance", f"must be in (0, 0.25], got {tol_rho}")
            if not tol > 0.0:
                err("solid_conduction_density_tolerance", "needs solid_conduction_tolerance > 0")


@dataclass(frozen=True)
class OutputConfig:
    """``[output]``.

    interval : float, s — VTK frame interval (0: first and last frame only). Default 0.
    checkpoint_interval : float, s — checkpoint interval in simulated time (0: none besides
        the wall-clock ones and the one at the end). Default 0.
    checkpoint_wall_s : float, s — also checkpoint whenever this much wall-clock time has
        passed since the last checkpoint (at the next step of a scene without laser, the next
        exchange of a coupled one), so a long run that is killed loses at most about this
        much work. 0 switches it off. Default 60. ``keyhole run`` / ``sph-server``
        ``--checkpoint-every SECONDS`` overrides it. Checkpoints never change the results.
    vtk : bool — write VTK frames. Default true.
    """

    interval: float = 0.0
    checkpoint_interval: float = 0.0
    checkpoint_wall_s: float = 60.0
    vtk: bool = True

    def validate(self, err):
        for key in ("interval", "checkpoint_interval", "checkpoint_wall_s"):
            if getattr(self, key) < 0:
                err(key, f"must be >= 0, got {getattr(self, key)}")


@dataclass(frozen=True)
class LaserConfig:
    """``[laser]``: the beam and the ray tracer's settings (a scene without it needs no client).

    power_W : float, W (>= 0). spot_diameter_m : float, m (> 0) — gaussian: 2w (1/e²);
        tophat: the disk's full diameter.
    profile : "gaussian" (default) or "tophat".
    position : 3 floats, m — a point on the beam axis at t = 0; default: above the centre of
        the top face of the particle boxes.
    velocity : 3 floats, m/s — welding speed (the beam moves); default at rest.
    waist_z : float, m — focus plane for a focused beam; default collimated.
    m2 : float — beam quality M². wavelength_m : float, m. Default 1.064e-6.
    optics : str — optics table name ("iron", "aluminium") or CSV path; default: the
        material's table. absorptivity : float — constant absorptance instead of a table.
    polarisation : "unpolarised" (default), "circular", "s", "p".
    n_rays, max_reflections, seed : ints — Monte-Carlo settings (defaults 100000, 50, 0).
    reflection : "specular" (default) or "lambert". sampling : "random" (default) or "sobol".
    """

    power_W: float | None = None
    spot_diameter_m: float | None = None
    profile: str = "gaussian"
    position: tuple[float, ...] | None = None
    velocity: tuple[float, ...] | None = None
    waist_z: float | None = None
    m2: float = 1.0
    wavelength_m: float = 1.064e-6
    optics: str = ""
    absorptivity: float | None = None
    polarisation: str = "unpolarised"
    n_rays: int = 100_000
    max_reflections: int = 50
    seed: int = 0
    reflection: str = "specular"
    sampling: str = "random"

    def validate(self, err):
        for key in ("power_W", "spot_diameter_m"):
            if getattr(self, key) is None:
                err(key, "is required")
        if not (self.power_W >= 0 and math.isfinite(self.power_W)):
            err("power_W", f"must be >= 0 W, got {self.power_W}")
        if not (self.spot_diameter_m > 0 and math.isfinite(self.spot_diameter_m)):
            err("spot_diameter_m", f"must be > 0 m, got {self.spot_diameter_m}")
        if self.profile not in ("gaussian", "tophat"):
            err("profile", f"must be 'gaussian' or 'tophat', got {self.profile!r}")
        for key in ("position", "velocity"):
            val = getattr(self, key)
            if val is not None and (len(val) != 3 or not all(math.isfinite(v) for v in val)):
                err(key, f"must be 3 finite numbers, got {val}")
        if not self.m2 >= 1.0:
            err("m2", f"must be >= 1, got {self.m2}")
        if not self.wavelength_m > 0:
            err("wavelength_m", f"must be > 0, got {self.wavelength_m}")
        if self.absorptivity is not None and not 0 <= self.absorptivity <= 1:
            err("absorptivity", f"must be in [0, 1], got {self.absorptivity}")
        if self.polarisation not in ("unpolarised", "circular", "s", "p"):
            err("polarisation", f"must be unpolarised, circular, s or p, got {self.polarisation!r}")
        if not 1 <= self.n_rays <= 50_000_000:
            err("n_rays", f"must be in [1, 5e7], got {self.n_rays}")
        if not 0 <= self.max_reflections <= 10_000:
            err("max_reflections", f"must be in [0, 10000], got {self.max_reflections}")
        if self.seed < 0:
            err("seed", f"must be >= 0, got {self.seed}")
        if self.reflection not in ("specular", "lambert"):
            err("reflection", f"must be 'specular' or 'lambert', got {self.reflection!r}")
        if self.sampling not in ("random", "sobol"):
            err("sampling", f"must be 'random' or 'sobol', got {self.sampling!r}")


@dataclass(frozen=True)
class CouplingConfig:
    """``[coupling]``: the exchange with the ray tracer (paper §4).

    exchange_interval_s : float, s — simulated time between surfaces. Default 1e-4 (paper).
    cone_angle_deg : float — scan-cone apex angle of the surface detection. Default 60.
    region_radius_m : float, m — surface detection and reconstruction only within this
        distance of the beam axis; default 1.5 spot diameters (3 w: the Gaussian tail beyond
        carries e^-18 of the power).
    reconstruction : "delaunay" (the paper's, convex craters) or "marching_cubes" (keeps
        undercuts). Default "delaunay".
    intensity_threshold : float, W/m² — triangles below it make no heat source. Default 100.
    min_reach_dx : float — heat-source reach is max(2 r_s, min_reach_dx · dx). Default 1.0.
    surface_z : float, m — the original surface, from which depth is measured; default the
        top of the particle boxes.
    source_follow : "beam" (default) or "none" — what a heat source does when the particles
        in its reach are gone within an interval (evaporated or flowed away): "beam" moves it
        along the beam direction to the first matter below (the rays that were absorbed there
        go on to the new surface, ``sph_server.heat.heat_sources.deposit(..., follow=)``);
        "none" is the paper's rule (the source stays at the old centroid, its power is booked
        as lost).
        "none" is retired as a modelling choice and kept only as the paper-literal setting
        (``scenes/spot_weld_iron_paper.toml``, ``scenes/seam_weld_aluminium_paper.toml`` and
        the studies in ``benchmarks/scenes/``): with the exchange trigger (f = 0.5) the quarter
        spot weld with "none" ends 7 % (0.5 ms) and 11 % (1.0 ms) below the deepest-surface
        band of "beam", one run to 1.0 ms, not shown to converge to the same limit
        (docs/results.md, "Exchanges at the surface's pace"). A run with "none" and
        ``exchange_trigger_dx`` says so in ``summary.json`` ``stability.warnings``.
    deposit : "sources" (default) or "vertices" — how a triangle's absorbed power P_s =
        I_s A_s reaches the particles. "sources": the paper's heat source at the centroid
        heating every receiver within max(2 r_s, min_reach_dx · dx), q_j += P_s / (ρ_j ζ_s)
        (eqs. 8–10). "vertices": the triangle's three vertex particles (the Delaunay mesh goes
        through surface particle centres) take P_s / 3 each, m_a q_a += P_s / 3 — the lumped
        (nodal) load of a uniform flux on a linear 3-node surface element, ∫ I N_a dA =
        I_s A_s / 3, a standard finite-element quadrature (Zienkiewicz, Taylor & Zhu, *The
        Finite Element Method: Its Basis and Fundamentals*, 6th ed.): the power absorbed on a
        surface element goes to the particles that carry it; local, no reach, Σ m q = Σ P_s
        exactly. A vertex particle gone before a re-deposit (deleted, or a wall) gives its share
        to the triangle's other vertex particles; a triangle with none left follows the beam
        (``source_follow = "beam"``: all of P_s to the first receiving particle below within
        its reach) or is booked lost ("none")
        (``sph_server.heat.heat_sources.deposit_vertices``). Needs ``reconstruction =
        "delaunay"`` (a marching-cubes mesh has no vertex particles); 3D only.
    exchange_trigger_dx : float — optional: exchange as soon as the surface under the beam
        has moved this fraction of dx since the last trace (mean displacement of the traced
        surface particles within the spot radius, plus what evaporation has eaten of them;
        ``sph_server.run.surface.BeamSurface.motion_stop``), ``exchange_interval_s`` apart at
        most. Default: none — fixed intervals of ``exchange_interval_s`` (the paper's).
        Checkpoints then come every round(checkpoint_interval / exchange_interval_s) exchanges.
    """

    exchange_interval_s: float = 1e-4
    cone_angle_deg: float = 60.0
    region_radius_m: float | None = None
    reconstruction: str = "delaunay"
    intensity_threshold: float = 100.0
    min_reach_dx: float = 1.0
    surface_z: float | None = None
    source_follow: str = "beam"
    exchange_trigger_dx: float | None = None
    deposit: str = "sources"

    def validate(self, err):
        if self.deposit not in ("sources", "vertices"):
            err("deposit", f"must be 'sources' or 'vertices', got {self.deposit!r}")
        if self.deposit == "vertices" and self.reconstruction != "delaunay":
            err("deposit", f"'vertices' needs reconstruction = 'delaunay' (the mesh's vertices "
                           f"are then surface particles), got reconstruction = "
                           f"{self.reconstruction!r}")
        if self.source_follow not in ("beam", "none"):
            err("source_follow", f"must be 'beam' or 'none', got {self.source_follow!r}")
        if self.exchange_trigger_dx is not None and not (
                self.exchange_trigger_dx > 0 and math.isfinite(self.exchange_trigger_dx)):
            err("exchange_trigger_dx", f"must be > 0 (a fraction of dx), got {self.exchange_trigger_dx}")
        if not (self.exchange_interval_s > 0 and math.isfinite(self.exchange_interval_s)):
            err("exchange_interval_s", f"must be > 0 s, got {self.exchange_interval_s}")
        if not 0 < self.cone_angle_deg < 180:
            err("cone_angle_deg", f"must be in (0, 180), got {self.cone_angle_deg}")
        if self.region_radius_m is not None and not self.region_radius_m > 0:
            err("region_radius_m", f"must be > 0 m, got {self.region_radius_m}")
        if self.reconstruction not in ("delaunay", "marching_cubes"):
            err("reconstruction", f"must be 'delaunay' or 'marching_cubes', got {self.reconstruction!r}")
        if not self.intensity_threshold >= 0:
            err("intensity_threshold", f"must be >= 0 W/m², got {self.intensity_threshold}")
        if not self.min_reach_dx >= 0:
            err("min_reach_dx", f"must be >= 0, got {self.min_reach_dx}")


@dataclass(frozen=True)
class DomainConfig:
    """``[domain]``: the simulated part of the body.

    symmetry : list of str — symmetry planes through the beam axis, any subset of
        ``["x", "y"]`` (the planes x = 0 and y = 0; in 2D only ``"x"``). The scene then holds
        only the part on the positive side of each plane; mirrored ghost particles stand for
        the rest (``sph_server.base.symmetry``), the ray tracer sees the full mirrored surface and
        ``summary.json`` reports full-body energies and masses. Every box must lie on the
        positive side (``lower >= 0`` along each plane's axis: a box that crosses a plane is
        an error naming it, never clipped silently), a laser's axis must lie in the planes
        and move along them. Default: none (the whole body is simulated).
    """

    symmetry: tuple[str, ...] = ()

    def validate(self, err):
        known = ("x", "y")
        for name in self.symmetry:
            if name not in known:
                err("symmetry", f"unknown plane {name!r} (known: {list(known)})")
        if len(set(self.symmetry)) != len(self.symmetry):
            err("symmetry", f"names a plane twice: {list(self.symmetry)}")
