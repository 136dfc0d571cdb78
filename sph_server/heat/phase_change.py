"""Phase change: melting, solidification and evaporation after each step (paper §2.1, Fig. 1).

The enthalpy ``h`` [J/kg] is the thermal state (``sph_server.heat.enthalpy``: the thermo table and
T(h) of Fig. 1). This term only *reads* it, so a phase change can neither create nor destroy
energy, however many ranges of Fig. 1 a particle crossed in one step:

* temperature ``T = T(h)`` for every particle (walls included: they conduct);
* a solid particle (phase 0) whose ``h`` is past the end of melting (``h > h_liq``) becomes
  fluid (phase 1); a fluid particle whose ``h`` fell below the start of solidification
  (``h < h_sol``) becomes solid. Inside the melting range a particle keeps its phase
  (hysteresis). Each change adds one to ``n_transitions`` (paper Fig. 7);
* a particle past the end of evaporation (``h > h_ev1 = h_ev0 + H_v``) is deleted (paper
  §2.1); its mass ``m`` and energy ``m h`` are booked as evaporated. A solid particle that
  jumps past ``h_ev1`` in one step is counted as melted first (one transition). Wall
  particles (``kind == KIND_WALL``) never change phase and are never deleted.

With ``[physics] evaporation = "mass_flux"`` (the default) :func:`evaporate_mass` runs first:
the vapour leaves the particle as it forms (Chen & Wang 2001's mass flux Q_s/(A H_v), the
flux of paper eq. 2) instead of staying in its enthalpy.

Pieces (one term, ``[physics] phase_change``):

* :func:`evaporate_mass`, :func:`apply_phase_change` — the numba kernels;
* :class:`PhaseChangeStep` — the after-step hook that runs them, deletes the particles and
  keeps the evaporated totals; then ``Σ m h (kept) + E_evaporated`` equals ``Σ m h`` before
  the call exactly;
* :class:`HeatingLimit` — the time-step limit that resolves melting and evaporation in time
  (``[solver] heating_fraction``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sph_server.heat.enthalpy import (C_S, H_EV0, H_EV1, H_F, H_LIQ, H_SOL, H_V,
                                 temperature_from_enthalpy)
from sph_server.base.kernels import distance2
from sph_server.base.particles import HEAT_FREE, KIND_WALL

__all__ = ["MIN_VOLUME_FRACTION", "apply_phase_change", "evaporate_mass", "PhaseChangeStep",
           "HeatingLimit"]

_I2_MAX = 32767
#: a particle with less than this fraction of its initial volume left has evaporated
MIN_VOLUME_FRACTION = 0.05
_NO_GHOSTS = np.zeros(0, dtype=np.int64)


@njit(cache=True)
def evaporate_mass(enthalpy, m, rho, volume0, v, q_source, dh, kind, heat_bc, moving, material,
                   params, x, nbr_start, nbr_idx, merged, ghost_src):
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
    enthalpy : (n,) float64, J/kg — written. m : (n,) float64, kg — written.
    rho : (n,) float64, kg/m³. volume0 : (n,) float64, m³ — initial volume dx^dim.
    v : (n, dim) float64, m/s — written (merges). q_source : (n,) float64, W/kg — written.
    dh : (n,) float64, W/kg — the simulation's stored rate (``sim.dh``), written.
    kind, heat_bc, moving, material : (n,) int8.
    params : (n_mat, N_THERMO) float64 — ``sph_server.heat.enthalpy.thermo_params_table``.
    x : (n + g, dim) float64, m — positions of the particles and of their g symmetry ghosts.
    nbr_start : (n + g + 1,) int64, nbr_idx : (nnz,) int32 — CSR list (ghost rows last).
    merged : (n,) bool — written: True for remnants handed to a neighbour (to be deleted).
    ghost_src : (g,) int64 — the particle each ghost mirrors (``sph_server.base.symmetry``; empty
        without symmetry planes). A remnant whose nearest neighbour is a ghost is added to
        the ghost's source: in the full body its mirror image is added to that particle.

    Returns
    -------
    mass_vapour : float, kg — Σ Δm.
    energy_vapour : float, J — Σ Δm h_ev1.
    n_merged : int
    """
    n = enthalpy.shape[0]
    dim = x.shape[1]
    m_vap = 0.0
    e_vap = 0.0
    for i in range(n):
        merged[i] = False
        if kind[i] == KIND_WALL or heat_bc[i] != HEAT_FREE:
            continue
        p = params[material[i]]
        enthalpy_i = enthalpy[i]
        if not (p[H_EV0] < enthalpy_i <= p[H_EV1]):
            continue
        dm = m[i] * (enthalpy_i - p[H_EV0]) / p[H_V]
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
        enthalpy[i] = p[H_EV0]
    n_merged = 0
    for i in range(n):
        if (kind[i] == KIND_WALL or heat_bc[i] != HEAT_FREE
                or m[i] >= MIN_VOLUME_FRACTION * rho[i] * volume0[i]):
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
            if (kind[j] == KIND_WALL or heat_bc[j] != HEAT_FREE or merged[j]
                    or m[j] < MIN_VOLUME_FRACTION * rho[j] * volume0[j]
                    or enthalpy[j] > params[material[j], H_EV1]):
                continue
            r2 = distance2(x, i, x, xj)
            if r2 < best_r2:
                best_r2 = r2
                best = j
        if best < 0:
            continue
        j = best
        mj = m[j] + m[i]
        enthalpy[j] = (m[j] * enthalpy[j] + m[i] * enthalpy[i]) / mj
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
def apply_phase_change(enthalpy, m, kind, material, params, T, phase, n_transitions, evaporated):
    """Update T, phase and transition counts from h; mark evaporated particles.

    Parameters
    ----------
    enthalpy : (n,) float64, J/kg — specific enthalpy (read only).
    m : (n,) float64, kg — mass.
    kind : (n,) int8 — KIND_MATTER (0) or KIND_WALL (2).
    material : (n,) int8 — row of ``params``.
    params : (n_mat, N_THERMO) float64 — ``sph_server.heat.enthalpy.thermo_params_table``.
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
    for i in range(enthalpy.shape[0]):
        p = params[material[i]]
        enthalpy_i = enthalpy[i]
        T[i] = temperature_from_enthalpy(enthalpy_i, p)
        evaporated[i] = False
        if kind[i] == KIND_WALL:
            continue
        if phase[i] == 0:
            if enthalpy_i > p[H_LIQ]:
                phase[i] = 1
                if n_transitions[i] < _I2_MAX:
                    n_transitions[i] += 1
        elif enthalpy_i < p[H_SOL]:
            phase[i] = 0
            if n_transitions[i] < _I2_MAX:
                n_transitions[i] += 1
        if enthalpy_i > p[H_EV1]:
            evaporated[i] = True
            n_ev += 1
            m_ev += m[i]
            e_ev += m[i] * enthalpy_i
    return n_ev, m_ev, e_ev


# --------------------------------------------------------------------------- after-step hook


class PhaseChangeStep:
    """Phase transitions + evaporation after each step; keeps the evaporated totals.

    ``evaporation`` (``[physics] evaporation``, default the scene's): "mass_flux" removes
    the vapour mass of every particle in the evaporation range after each step
    (:func:`evaporate_mass`: Δm = m (h − h_ev0)/H_v leaves with
    h_ev1 = h_ev0 + H_v, booked as evaporated mass and energy) and deletes the particles
    whose volume is below ``MIN_VOLUME_FRACTION`` of their initial one (their liquid rest
    goes to a neighbour); "enthalpy" only deletes particles past h_ev1 (paper §2.1 as
    written). Either way Σ m h (kept) + E_evaporated is unchanged by the call.
    ``evaporated_count`` counts deleted particles; ``evaporated_mass`` / ``_energy`` all
    vapour, from partly and wholly evaporated particles.
    """

    def __init__(self, sim, evaporation=None):
        if not sim.has_thermal:
            raise ValueError("phase change needs a thermal state: give the scene a material")
        if evaporation is None:
            evaporation = sim.scene.physics.evaporation
        if evaporation not in ("mass_flux", "enthalpy"):
            raise ValueError(f"evaporation must be 'mass_flux' or 'enthalpy', got {evaporation!r}")
        self.mass_flux = evaporation == "mass_flux"
        self.params = np.ascontiguousarray(sim.params_table)
        self.evaporated_mass = 0.0
        self.evaporated_energy = 0.0
        self.evaporated_count = 0
        self._mask = np.zeros(0, dtype=np.bool_)
        self._merged = np.zeros(0, dtype=np.bool_)

    def __call__(self, sim) -> int:
        """Apply to ``sim`` now; returns the number of particles deleted."""
        p = sim.particles
        n = p.n
        if self._mask.shape[0] != n:
            self._mask = np.zeros(n, dtype=np.bool_)
            self._merged = np.zeros(n, dtype=np.bool_)
        n_merged = 0
        if self.mass_flux:
            pa = sim.with_ghosts()  # the rows the neighbour list indexes (symmetry ghosts last)
            if sim.nbr_start is None or sim.nbr_start.shape[0] != pa.n + 1:
                sim.refresh_neighbours()
                pa = sim.with_ghosts()
            src = sim.ghosts.src if pa.n > n else _NO_GHOSTS
            m_vap, e_vap, n_merged = evaporate_mass(
                p.h, p.m, p.rho, p.volume0, p.v, p.q_source,
                sim.dh[:n] if sim.dh.shape[0] == pa.n else sim.dh, p.kind, p.heat_bc,
                sim.moving[:n], p.material, self.params, pa.x, sim.nbr_start, sim.nbr_idx,
                self._merged, src)
            self.evaporated_mass += float(m_vap)
            self.evaporated_energy += float(e_vap)
        old_phase = p.phase.copy()
        n_ev, m_ev, e_ev = apply_phase_change(p.h, p.m, p.kind, p.material, self.params,
                                              p.T, p.phase, p.n_transitions, self._mask)
        if n_merged:
            self._mask |= self._merged
            n_ev = int(np.count_nonzero(self._mask))
        if n_ev:
            self.evaporated_count += int(n_ev)
            self.evaporated_mass += float(m_ev)
            self.evaporated_energy += float(e_ev)
            sim.delete_particles(self._mask)
            self._mask = np.zeros(p.n, dtype=np.bool_)
            self._merged = np.zeros(p.n, dtype=np.bool_)
            sim.refresh_masks()
        elif np.any(old_phase != p.phase):
            sim.refresh_masks()
        return int(n_ev)


# --------------------------------------------------------------------------- time-step limit


@njit(cache=True)
def _max_rate_ratio(dh, material, scale):
    worst = 0.0
    for i in range(dh.shape[0]):
        r = abs(dh[i]) / scale[material[i]]
        if r > worst:
            worst = r
    return worst


@njit(cache=True)
def _max_rate_ratio_mass_flux(dh, enthalpy, m, rho, volume0, material, scale, h_ev0, H_v):
    """As :func:`_max_rate_ratio`, but a particle heated on the evaporation plateau
    (h ≥ h_ev0, dh > 0) counts by the vapour mass it loses per step, in units of its
    initial mass: dh Δt (m/ρ)/(V0 H_v)."""
    worst = 0.0
    for i in range(dh.shape[0]):
        k = material[i]
        if dh[i] > 0.0 and enthalpy[i] >= h_ev0[k]:
            r = dh[i] * m[i] / (rho[i] * volume0[i] * H_v[k])
        else:
            r = abs(dh[i]) / scale[k]
        if r > worst:
            worst = r
    return worst


class HeatingLimit:
    """dt ≤ fraction · min(H_f, 100 K · c_s) / |dh/dt|_max (a registered term, no forces).

    With ``evaporation = "mass_flux"`` a particle heated on the evaporation plateau does not
    change its enthalpy (its vapour leaves, :func:`evaporate_mass`); for
    it the limit is on the vapour mass per step instead: at most ``fraction`` of its initial
    mass, dt ≤ fraction · H_v V0 / (V |dh/dt|). (Its W/kg grows as it shrinks while its
    power stays; the enthalpy form of the limit would make the step collapse with its mass.)
    """

    name = "heating"

    def __init__(self, params_table, fraction: float = 0.1, evaporation: str = "enthalpy"):
        params = np.asarray(params_table)
        self.scale = np.minimum(params[:, H_F], 100.0 * params[:, C_S]).astype(np.float64)
        self.scale = np.where(self.scale > 0, self.scale, 1.0)
        self.h_ev0 = np.ascontiguousarray(params[:, H_EV0], dtype=np.float64)
        self.H_v = np.ascontiguousarray(params[:, H_V], dtype=np.float64)
        self.fraction = float(fraction)
        if evaporation not in ("mass_flux", "enthalpy"):
            raise ValueError(f"evaporation must be 'mass_flux' or 'enthalpy', got {evaporation!r}")
        self.mass_flux = evaporation == "mass_flux"

    def add_rates(self, sim, a, dh):
        return None

    def dt_limit(self, sim) -> float:
        dh = sim.dh
        if dh is None or dh.shape[0] == 0:
            return np.inf
        p = sim.particles
        if self.mass_flux:
            worst = _max_rate_ratio_mass_flux(dh, p.h, p.m, p.rho, p.volume0, p.material,
                                              self.scale, self.h_ev0, self.H_v)
        else:
            worst = _max_rate_ratio(dh, p.material, self.scale)
        return self.fraction / worst if worst > 0 else np.inf
