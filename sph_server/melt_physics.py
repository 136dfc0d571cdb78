"""After-step physics of the melt: phase transitions and evaporation (paper §2.1).

:class:`PhaseChangeStep` runs after every SPH step when ``[physics] phase_change`` is on:
it updates T, phase and transition counts from the enthalpy
(``sph_server.phase_change.apply_phase_change``), deletes the particles that have taken up
all of H_v and books their mass and energy as evaporated. The enthalpy is only read, so
Σ m h (kept) + E_evaporated is unchanged by it, whatever ranges a particle crossed.

:class:`HeatingLimit` is a time-step limit for strongly heated particles: no particle's
enthalpy may change by more than ``fraction`` of the smallest latent range (H_f, or c_s·100 K
when that is smaller) in one step, so that melting and evaporation are resolved in time
rather than jumped (the energy is conserved either way; the limit is for accuracy of T(t)
and of the recoil's evaporation power).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from sph_server.enthalpy import C_S, H_F
from sph_server.phase_change import apply_phase_change


class PhaseChangeStep:
    """Phase transitions + evaporation after each step; keeps the evaporated totals."""

    def __init__(self, sim):
        if not sim.has_thermal:
            raise ValueError("phase change needs a thermal state: give the scene a material")
        self.params = np.ascontiguousarray(sim.params_table)
        self.evaporated_mass = 0.0
        self.evaporated_energy = 0.0
        self.evaporated_count = 0
        self._mask = np.zeros(0, dtype=np.bool_)

    def __call__(self, sim) -> int:
        """Apply to ``sim`` now; returns the number of particles deleted."""
        p = sim.particles
        n = p.n
        if self._mask.shape[0] != n:
            self._mask = np.zeros(n, dtype=np.bool_)
        old_phase = p.phase.copy()
        n_ev, m_ev, e_ev = apply_phase_change(p.h, p.m, p.kind, p.material, self.params,
                                              p.T, p.phase, p.n_transitions, self._mask)
        if n_ev:
            self.evaporated_count += int(n_ev)
            self.evaporated_mass += float(m_ev)
            self.evaporated_energy += float(e_ev)
            sim.delete_particles(self._mask)
            self._mask = np.zeros(p.n, dtype=np.bool_)
            sim.refresh_masks()
        elif np.any(old_phase != p.phase):
            sim.refresh_masks()
        return int(n_ev)


@njit(cache=True)
def _max_rate_ratio(dh, material, scale):
    worst = 0.0
    for i in range(dh.shape[0]):
        r = abs(dh[i]) / scale[material[i]]
        if r > worst:
            worst = r
    return worst


class HeatingLimit:
    """dt ≤ fraction · min(H_f, 100 K · c_s) / |dh/dt|_max (a registered term, no forces)."""

    name = "heating"

    def __init__(self, params_table, fraction: float = 0.1):
        params = np.asarray(params_table)
        self.scale = np.minimum(params[:, H_F], 100.0 * params[:, C_S]).astype(np.float64)
        self.scale = np.where(self.scale > 0, self.scale, 1.0)
        self.fraction = float(fraction)

    def add_rates(self, sim, a, dh):
        return None

    def dt_limit(self, sim) -> float:
        dh = sim.dh
        if dh is None or dh.shape[0] == 0:
            return np.inf
        worst = _max_rate_ratio(dh, sim.particles.material, self.scale)
        return self.fraction / worst if worst > 0 else np.inf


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
        out = np.any((p.x < self.lower) | (p.x > self.upper), axis=1) & (p.kind != 2)
        n = int(np.count_nonzero(out))
        if n:
            self.ejected_count += n
            self.ejected_mass += float(np.sum(p.m[out]))
            self.ejected_energy += float(np.sum(p.m[out] * p.h[out]))
            sim.delete_particles(out)
            sim.refresh_masks()
        return n
