"""Spatter that leaves the simulated region is deleted and booked (:class:`EjectionLimit`)."""

from __future__ import annotations

import numpy as np

from sph_server.base.particles import KIND_WALL

__all__ = ["EjectionLimit"]


class EjectionLimit:
    """Delete particles that left the simulated region (spatter) and book them.

    The region is the bounding box of the scene's particle boxes, widened by ``margin`` (m)
    on every side. A particle thrown beyond it no longer interacts with the plate; keeping it
    would only shrink every time step (its speed governs the neighbour-list rebuilds). Its
    mass and enthalpy m h are booked as ejected, so the energy book still closes exactly.
    """

    def __init__(self, lower, upper, margin):
        self.lower = np.asarray(lower, dtype=np.float64) - margin
        self.upper = np.asarray(upper, dtype=np.float64) + margin
        self.ejected_mass = 0.0
        self.ejected_energy = 0.0
        self.ejected_count = 0

    def __call__(self, sim) -> int:
        p = sim.particles
        out = np.any((p.x < self.lower) | (p.x > self.upper), axis=1) & (p.kind != KIND_WALL)
        n = int(np.count_nonzero(out))
        if n:
            self.ejected_count += n
            self.ejected_mass += float(np.sum(p.m[out]))
            self.ejected_energy += float(np.sum(p.m[out] * p.h[out]))
            sim.delete_particles(out)
            sim.refresh_masks()
        return n
