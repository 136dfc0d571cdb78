"""The thermo-elastic solid (kind ``solid``, ``[physics] solid``).

* ``elastic`` — solid particles (kind 0, phase solid) move as a thermo-elastic SPH solid:
  Hooke's law with the Jaumann rate, thermal strain and the artificial stress [GMS01]
  (``sph_server.solid.elastic_solid``: formulas and sources); the melt sees them as moving Adami
  walls and they take the reaction pair by pair.  Its integrated state (the deviatoric stress
  ``S``, its stress-free ``rho_free``, ``T_free``, ``w_ref``) lives beside x, v, rho in the Simulation,
  which integrates it (and, with ``[solver] solid_substeps``, in substeps:
  ``Simulation._multirate_step``; with ``[solver] solid_formulation = "total_lagrangian"``
  the substeps' own rates are ``sph_server.solid.total_lagrangian``'s).
* ``rigid`` — the "none" of this kind: solid particles stay fixed, are walls for the melt
  (``sph_server.terms.fluid``) and only conduct heat.

Time-step limit ``elastic`` cfl h / (c_p/sqrt(s) + |v|max) (s the mass scaling, ``[solver]
solid_mass_scaling``; times the substep cap with substeps), ``force`` when the melt gives
none, and ``neighbour_skin`` (``Simulation._skin_dt``): dt (|v|max + dt/2 |a|max) <= 0.45
skin over every moving particle, so that no particle (a fast frozen drop included) moves
past the half skin the neighbour list allows in one step.
"""

from __future__ import annotations

import math

import numpy as np

from sph_server.solid.elastic_solid import PAIRS_ALL, PAIRS_COUPLING, solid_rates
from sph_server.solid.mass_scaling import QuasiStaticBook
from sph_server.solver.integrator import max_speed_accel
from sph_server.terms import Field, TermBase, term

_EMPTY1 = np.empty(0, dtype=np.float64)
_EMPTY2 = np.empty((0, 0), dtype=np.float64)
_EMPTY3 = np.empty((0, 0, 0), dtype=np.float64)


@term("solid", "elastic")
class ElasticSolid(TermBase):
    """Rates of the elastic solid and the melt-solid pairs (module docstring)."""

    name = "elastic"
    reads_temperature = True
    fields = (Field("S", "(n, dim, dim)", "Pa"), Field("rho_free", "(n,)", "kg/m^3"),
              Field("T_free", "(n,)", "K"), Field("w_ref", "(n,)", "1/m^dim"))

    def __init__(self, scene, sim):
        """The stress S, rho_free and T_free live on the Simulation, which integrates them
        (``solver/step.py``); the term adds their rates and, with mass scaling or substeps,
        books whether the solid is quasi-static (``sph_server.solid.mass_scaling``)."""
        self.book = (QuasiStaticBook(sim) if sim.multirate or sim.solid_inertia != 1.0
                     else None)

    def book_step(self, sim, dt):
        if self.book is not None:
            self.book.book(sim, dt)

    def add_rates(self, sim, r):
        p = sim.particles
        fl = sim.fluid_on
        if not fl:
            sim._solid_stress()  # with the melt on, its term has done this before its walls
        mr = sim.multirate
        solid_rates(p.x, p.v, p.m, p.rho, sim.S, sim.sig, sim.R_as, sim.solid,
                    sim.mobile, sim.rho_eff if fl else _EMPTY1,
                    sim.p_wall if fl else _EMPTY1, sim.v_visc if fl else _EMPTY2,
                    sim.nbr_start, sim.nbr_idx, sim.h, sim.kernel, sim.w_norm,
                    sim.mu, sim.c_solid_av, sim.alpha_solid, sim.n_as, sim.w_dp, sim.w_ref,
                    sim.c0, sim.alpha, sim.nu, sim.gravity, 1.0 / sim.solid_inertia,
                    PAIRS_COUPLING if mr else PAIRS_ALL, sim.solid_support, sim.c2_solid, r.a,
                    _EMPTY1 if mr else r.drho, _EMPTY3 if mr else r.dS)
        if mr and r.fast:
            sim._solid_fast_rates(sim.a_fast, sim.drho_fast, sim.dS, p.T)

    def dt_limits(self, sim):
        if sim.n_solid <= 0:
            return {}
        sv = sim.scene.solver
        vmax, amax = max_speed_accel(sim.particles.v, sim.a, sim.moving)
        # with substeps the melt step may hold up to substeps_cap of the solid's steps
        lim = {"elastic": sim.substeps_cap * sim._elastic_dt(vmax) if sim.multirate
               else sim._elastic_dt(vmax)}
        if amax > 0:
            lim["force"] = sv.force_factor * math.sqrt(sim.h / amax)
        skin = sim._skin_dt()  # no particle past what the neighbour list allows in a step
        if skin < math.inf:
            lim["neighbour_skin"] = skin
        return lim


term("solid", "rigid")(lambda scene, sim: None)  # the "none" of this kind
