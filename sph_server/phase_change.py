"""Phase transitions after each step: melting, solidification, evaporation (paper §2.1).

The enthalpy ``h`` is the state (``sph_server.enthalpy``); this kernel only *reads* it, so a
phase change can neither create nor destroy energy, however many ranges of Fig. 1 a particle
crossed in one step:

* temperature ``T = T(h)`` for every particle (walls included: they conduct);
* a solid particle (phase 0) whose ``h`` is past the end of melting (``h > h_liq``) becomes
  fluid (phase 1); a fluid particle whose ``h`` fell below the start of solidification
  (``h < h_sol``) becomes solid. Inside the melting range a particle keeps its phase
  (hysteresis). Each change adds one to ``n_transitions`` (paper Fig. 7);
* a particle past the end of evaporation (``h > h_ev1 = h_ev0 + H_v``) is marked in
  ``evaporated``; its mass ``m`` and energy ``m h`` are returned as booked evaporated
  (mass, J). A solid particle that jumps past ``h_ev1`` in one step is counted as melted
  first (one transition) and then marked. Wall particles (``kind == 2``) never change phase
  and are never marked.

The array compaction is the particle container's: after this kernel, delete the particles
where ``evaporated`` is true and add the returned mass and energy to the run's evaporated
totals. Then ``Σ m h (kept) + E_evaporated`` equals ``Σ m h`` before the call exactly.

Use from a step::

    params = thermo_params_table(materials)           # (n_mat, N_THERMO), once
    n_ev, m_ev, E_ev = apply_phase_change(p.h, p.m, p.kind, p.material, params,
                                          p.T, p.phase, p.n_transitions, evaporated)
    if n_ev: perm = particles.delete(evaporated); totals += (m_ev, E_ev)
"""

from __future__ import annotations

from numba import njit

from sph_server.enthalpy import H_EV1, H_LIQ, H_SOL, temperature_from_enthalpy

__all__ = ["WALL", "apply_phase_change"]

WALL = 2  # particle kind that never melts (docs/internals.md)
_I2_MAX = 32767


@njit(cache=True)
def apply_phase_change(h, m, kind, material, params, T, phase, n_transitions, evaporated):
    """Update T, phase and transition counts from h; mark evaporated particles.

    Parameters
    ----------
    h : (n,) float64, J/kg — specific enthalpy (read only).
    m : (n,) float64, kg — mass.
    kind : (n,) int8 — 0 fluid-capable, 2 wall.
    material : (n,) int8 — row of ``params``.
    params : (n_mat, N_THERMO) float64 — ``sph_server.enthalpy.thermo_params_table``.
    T : (n,) float64, K — written: T(h).
    phase : (n,) int8 — 0 solid, 1 fluid; updated with hysteresis.
    n_transitions : (n,) int16 — incremented per melting / solidification (saturates).
    evaporated : (n,) bool — written: True where h > h_ev1 (to be deleted).

    Returns
    -------
    n_evaporated : int
    mass_evaporated : float, kg — Σ m over marked particles.
    energy_evaporated : float, J — Σ m h over marked particles.
    """
    n_ev = 0
    m_ev = 0.0
    e_ev = 0.0
    for i in range(h.shape[0]):
        p = params[material[i]]
        hi = h[i]
        T[i] = temperature_from_enthalpy(hi, p)
        evaporated[i] = False
        if kind[i] == WALL:
            continue
        if phase[i] == 0:
            if hi > p[H_LIQ]:
                phase[i] = 1
                if n_transitions[i] < _I2_MAX:
                    n_transitions[i] += 1
        elif hi < p[H_SOL]:
            phase[i] = 0
            if n_transitions[i] < _I2_MAX:
                n_transitions[i] += 1
        if hi > p[H_EV1]:
            evaporated[i] = True
            n_ev += 1
            m_ev += m[i]
            e_ev += m[i] * hi
    return n_ev, m_ev, e_ev
