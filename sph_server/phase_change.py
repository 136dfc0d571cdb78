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

With ``[physics] evaporation = "mass_flux"`` (the default) :func:`evaporate_mass` runs first:
the vapour leaves the particle as it forms instead of staying in its enthalpy (see there).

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

import math

from sph_server.enthalpy import H_EV0, H_EV1, H_LIQ, H_SOL, H_V, temperature_from_enthalpy
from sph_server.kernels import distance2

__all__ = ["WALL", "MIN_VOLUME_FRACTION", "apply_phase_change", "evaporate_mass"]

WALL = 2  # particle kind that never melts (docs/internals.md)
HEAT_FREE = 0  # sph_server.particles.HEAT_FREE: only these take up (and lose) enthalpy
_I2_MAX = 32767
#: a particle with less than this fraction of its initial volume left has evaporated
MIN_VOLUME_FRACTION = 0.05


@njit(cache=True)
def evaporate_mass(h, m, rho, volume0, v, q_source, dh, kind, heat_bc, moving, material, params,
                   x, nbr_start, nbr_idx, merged, ghost_src):
    """Vapour leaves the melt as it forms: the Chen–Wang mass flux, with its latent heat.

    Paper eq. 2 is the momentum flux of a vapour mass flux ṁ = Q_s/(A H_v) (Chen & Wang
    2001, J. Phys. D 34, 2637; physics_data.md §3.2): a particle spending Q_s in
    evaporation sends Q_s/H_v kg/s of vapour away. Over a step that is the enthalpy it took
    up beyond the start of evaporation, so for every particle with h_ev0 < h ≤ h_ev1 (not a
    wall, heat_bc free) the vapour mass and its energy are

        Δm = m (h − h_ev0) / H_v,      ΔE = Δm (h_ev0 + H_v) = Δm h_ev1,

    and the particle keeps m − Δm at h = h_ev0 (T = T_v). Σ m h + ΔE is unchanged exactly
    (m h = (m − Δm) h_ev0 + Δm h_ev1). Its heat source q_source [W/kg] is scaled by
    m/(m − Δm), so the power the ray tracer gave it stays on the matter that remains, and so
    is its stored rate dh [W/kg] (the next step's predictor uses it: the power m dh it stands
    for, laser and conduction, is kept, and the energy the step puts in stays Σ m q Δt).
    Particles past h_ev1 are left to :func:`apply_phase_change` (whole particle evaporated).

    A particle whose volume m/ρ has fallen below ``MIN_VOLUME_FRACTION`` of its initial
    volume ``volume0`` has evaporated (paper §2.1: deleted when evaporation is complete). Its
    remaining liquid (at h_ev0) is not vapour — it has not taken up its H_v — so it is added
    to its nearest neighbour that is not a wall, is heat-free, evaporating-not-finished and
    not itself such a remnant: mass and m h are kept (h_j becomes the mass-weighted mean),
    and momentum too where both move. The particle is then marked in ``merged`` for
    deletion. A remnant with no such neighbour within the list stays.

    Parameters
    ----------
    h : (n,) float64, J/kg — written. m : (n,) float64, kg — written.
    rho : (n,) float64, kg/m³. volume0 : (n,) float64, m³ — initial volume dx^dim.
    v : (n, dim) float64, m/s — written (merges). q_source : (n,) float64, W/kg — written.
    dh : (n,) float64, W/kg — the simulation's stored rate (``sim.dh``), written.
    kind, heat_bc, moving, material : (n,) int8.
    params : (n_mat, N_THERMO) float64 — ``sph_server.enthalpy.thermo_params_table``.
    x : (n + g, dim) float64, m — positions of the particles and of their g symmetry ghosts.
    nbr_start : (n + g + 1,) int64, nbr_idx : (nnz,) int32 — CSR list (ghost rows last).
    merged : (n,) bool — written: True for remnants handed to a neighbour (to be deleted).
    ghost_src : (g,) int64 — the particle each ghost mirrors (``sph_server.symmetry``; empty
        without symmetry planes). A remnant whose nearest neighbour is a ghost is added to
        the ghost's source: in the full body its mirror image is added to that particle.

    Returns
    -------
    mass_vapour : float, kg — Σ Δm.
    energy_vapour : float, J — Σ Δm h_ev1.
    n_merged : int
    """
    n = h.shape[0]
    dim = x.shape[1]
    m_vap = 0.0
    e_vap = 0.0
    for i in range(n):
        merged[i] = False
        if kind[i] == WALL or heat_bc[i] != HEAT_FREE:
            continue
        p = params[material[i]]
        hi = h[i]
        if not (p[H_EV0] < hi <= p[H_EV1]):
            continue
        dm = m[i] * (hi - p[H_EV0]) / p[H_V]
        m_new = m[i] - dm
        if m_new <= 0.0:
            continue  # all of it: apply_phase_change deletes the whole particle
        m_vap += dm
        e_vap += dm * p[H_EV1]
        f = m[i] / m_new
        q_source[i] *= f
        if dh.shape[0] == n:
            dh[i] *= f
        m[i] = m_new
        h[i] = p[H_EV0]
    n_merged = 0
    for i in range(n):
        if kind[i] == WALL or heat_bc[i] != HEAT_FREE or m[i] >= MIN_VOLUME_FRACTION * rho[i] * volume0[i]:
            continue
        best = -1
        best_r2 = math.inf
        for k in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[k]
            xj = j
            if j >= n:  # a symmetry ghost stands for its source
                j = ghost_src[j - n]
            if j == i:
                continue
            if (kind[j] == WALL or heat_bc[j] != HEAT_FREE or merged[j]
                    or m[j] < MIN_VOLUME_FRACTION * rho[j] * volume0[j]
                    or h[j] > params[material[j], H_EV1]):
                continue
            r2 = distance2(x, i, x, xj)
            if r2 < best_r2:
                best_r2 = r2
                best = j
        if best < 0:
            continue
        j = best
        mj = m[j] + m[i]
        h[j] = (m[j] * h[j] + m[i] * h[i]) / mj
        q_source[j] *= m[j] / mj  # j keeps its power; i's goes with i (redeposited)
        if dh.shape[0] == n:
            dh[j] *= m[j] / mj
        if moving[i] != 0 and moving[j] != 0:
            for d in range(dim):
                v[j, d] = (m[j] * v[j, d] + m[i] * v[i, d]) / mj
        m[j] = mj
        merged[i] = True
        n_merged += 1
    return m_vap, e_vap, n_merged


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
