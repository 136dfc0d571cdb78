"""Spatter that leaves the simulated region, or whose density leaves the valid range, is deleted
and booked (:class:`EjectionLimit`)."""

from __future__ import annotations

import numpy as np

from sph_server.base.particles import KIND_WALL

__all__ = ["EjectionLimit"]


class EjectionLimit:
    """Delete particles that left the simulated region (spatter) or the valid density range,
    and book them.

    The region is the bounding box of the scene's particle boxes, widened by ``margin`` (m)
    on every side. A particle thrown beyond it no longer interacts with the plate; keeping it
    would only shrink every time step (its speed governs the neighbour-list rebuilds).

    The valid density range is ``rho_lo <= rho <= rho_hi`` (kg/m³, from
    ``[fluid] density_limits`` times rho0) for the particles whose density is integrated
    (``sim.moving``). A weakly compressible particle far outside it is not a state of the
    melt: at rho = 0.7 rho0 the Tait pressure B((rho/rho0)^7 - 1) is already -0.92 B, a
    tension no liquid holds, and the continuity equation, which has no floor, can drive a
    particle torn out of a jet (or paired with its mirror image at a symmetry plane) on to
    rho <= 0, where the heat sources (eq. 10, 1/rho) and the equation of state fail. Such a
    particle is taken out of the simulation as DualSPHysics does with its ``RhopOutMin`` /
    ``RhopOutMax`` particles (Crespo et al. 2015, Comput. Phys. Commun. 187, 204, §4.8,
    default 700 / 1300 kg/m³ for water, i.e. 0.7 / 1.3 rho0).

    Either way the particle's mass and enthalpy m h are booked as ejected, so the energy book
    still closes exactly; ``density_out_count`` counts the particles taken out for their
    density (they are in ``ejected_count`` too).
    """

    def __init__(self, lower, upper, margin, rho_lo=0.0, rho_hi=np.inf):
        self.lower = np.asarray(lower, dtype=np.float64) - margin
        self.upper = np.asarray(upper, dtype=np.float64) + margin
        self.rho_lo = float(rho_lo)
        self.rho_hi = float(rho_hi)
        self.ejected_mass = 0.0
        self.ejected_energy = 0.0
        self.ejected_count = 0
        self.density_out_count = 0

    def __call__(self, sim) -> int:
        p = sim.particles
        out = np.any((p.x < self.lower) | (p.x > self.upper), axis=1) & (p.kind != KIND_WALL)
        moving = np.asarray(sim.moving[:p.n]) != 0
        bad_rho = moving & (p.kind != KIND_WALL) & ~((p.rho >= self.rho_lo) & (p.rho <= self.rho_hi))
        if bad_rho.any():
            self.density_out_count += int(np.count_nonzero(bad_rho & ~out))
            out |= bad_rho
        n = int(np.count_nonzero(out))
        if n:
            self.ejected_count += n
            self.ejected_mass += float(np.sum(p.m[out]))
            self.ejected_energy += float(np.sum(p.m[out] * p.h[out]))
            sim.delete_particles(out)
            sim.refresh_masks()
        return n
