"""Recoil pressure of evaporation on the melt's surface (paper §2.2): the term
:class:`RecoilPressure`. The closure (eqs. 2–7, Chen & Wang 2001) is
:mod:`sph_server.surface.recoil`; the kernels that pick the evaporating particles and
spread their force, :mod:`sph_server.surface.recoil_spreading`.

Which particles evaporate, and how much (the term, :class:`RecoilPressure`)
-------------------------------------------------------------------------
A liquid particle i whose enthalpy is in the evaporation range (h_ev0 ≤ h_i < h_ev1) and
that lies on the free surface (cover-vector test, paper eqs. 11–12, outward unit normal
n̂_i) spends the power Q_s,i in evaporation: by eq. 4, Q_s,i = (h_i − h_ev0) m_i / Δt
(``mode = "eq4"``, the paper's), or by default (``mode = "increment"``) the power that flows
into the evaporation range now, Q_s,i = m_i max(dh_i/dt, 0). Eq. 4 makes p_s grow as 1/Δt
at a fixed excess enthalpy (docs/recoil_dt_study.md); the rate form gives the same T_s, p_s
at every Δt for a particle absorbing a given power. (With ``[physics] evaporation =
"mass_flux"`` the vapour leaves after every step and h is back at h_ev0, so eq. 4's excess is
the step's own and the two agree to O(Δt).) Evaporating particles that are not on the
surface get no recoil (their vapour has nowhere to go).

The area A of eqs. 2 and 5 (``[physics] recoil_area``, :func:`recoil_area`):
* ``"particle"`` (default): A = dx^(dim−1), the patch one particle stands for: ṁ_i is the
  local mass flux — the one ``sph_server.heat.phase_change.evaporate_mass`` removes — and eq. 5
  gives the local surface temperature (the closure applied pointwise; physics_data.md §3.2),
  independent of the spot and of dx.
* ``"spot"``: A = π r_spot² (3D; 2 r_spot per unit depth in 2D) — the paper's words "A is the
  area of the laser spot at the surface" (eq. 2): each particle's share of the spot-mean
  pressure; T_s stays near T_v and p_s,i ∝ Q_s,i / A_spot.
Both give the same total force to within the √T_s of the vapour's speed: F_i = p_s,i A =
(Q_s,i/H_v) √(π k_B T_s,i/(2 m_v)), the momentum flux of the vapour mass flux Q_s,i/H_v.

The reach of the pressure (``[physics] recoil_reach_m`` = R, ``"particle"`` only): unset
(default), F_i is spread with the kernel's weights W(r, h) over the receivers within 2h, a
patch that shrinks with dx; set, with W(r, h_R), h_R = R/2, over the receivers within R, a
patch of fixed physical size at every dx (R = 2h reproduces the default's weights; R ≤ 2h
uses the neighbour list, R > 2h a radius search,
:func:`sph_server.surface.recoil_spreading._spread_pairs`). The total force is Σ_i F_i either
way.

Outputs per particle (for frames): ``p_recoil`` (Pa) — the pressure acting on particle j,
Σ f_j / dx^(dim−1); ``p_evap`` (Pa) — eq. 2's p_s,i of an evaporating particle;
``T_surface`` (K) — its T_s. ``last_force_N`` and ``last_vapour_kg_s`` are Σ_i F_i and
Σ_i Q_s,i/H_v of the last evaluation. Δt in eq. 4 (``mode = "eq4"`` only) is the previous
step's (``sim.dt``); at the first step eq. 4 applies no recoil.

Where the pressure acts: F_i is spread over the surface particles in reach of i that face
the same way, f_j = F_i w_ij V_j / Σ_k w_ik V_k along their inward normal
(:mod:`sph_server.surface.recoil_spreading`, which gives w_ij and the sources).
"""

from __future__ import annotations

import math

import numpy as np

from scipy.spatial import cKDTree

from sph_server.base.kernels import kernel_sigma
from sph_server.base.symmetry import image_signs
from sph_server.heat.enthalpy import H_V
from sph_server.surface.recoil import recoil_params
from sph_server.surface.recoil_spreading import (
    _candidates, _mark_reach_csr, _mark_reach_radius, _sources, _spread_kernel, _spread_pairs,
    _spread_tophat)
from sph_server.surface.surface_detection import detect_surface_kernel

__all__ = ["recoil_area", "check_reach", "RecoilPressure"]


def check_reach(reach_m) -> float | None:
    """``[physics] recoil_reach_m``: None (the kernel's 2h) or a positive finite float, m.

    Raises ValueError naming the key for anything else (a bool, a string, 0, a negative
    number, inf, nan)."""
    if reach_m is None:
        return None
    if isinstance(reach_m, bool) or not isinstance(reach_m, (int, float)):
        raise ValueError(f"recoil_reach_m must be a number (m), got {reach_m!r}")
    if not (reach_m > 0 and math.isfinite(reach_m)):
        raise ValueError(f"recoil_reach_m must be > 0 m and finite, got {reach_m!r}")
    return float(reach_m)


def recoil_area(mode: str, dim: int, dx: float, spot_radius_m: float | None) -> float:
    """A of eqs. 2 and 5 (m² in 3D, m per unit depth in 2D) for ``[physics] recoil_area``.

    "particle": dx^(dim−1); "spot": π r_spot² (3D) or 2 r_spot (2D), r_spot the laser spot's
    radius (spot_diameter_m / 2). See the module docstring for the sources and the default.
    """
    if mode == "particle":
        return dx ** (dim - 1)
    if mode == "spot":
        if spot_radius_m is None or not (spot_radius_m > 0 and math.isfinite(spot_radius_m)):
            raise ValueError(f"recoil area 'spot' needs the laser spot radius > 0 m, got {spot_radius_m!r}")
        return math.pi * spot_radius_m ** 2 if dim == 3 else 2.0 * spot_radius_m
    raise ValueError(f"recoil area must be 'particle' or 'spot', got {mode!r}")


class RecoilPressure:
    """Registered SPH term: recoil pressure of the evaporating surface on the melt's surface layer.

    Parameters
    ----------
    materials : sequence of Material (row = particle ``material`` index)
    thermo : (n_mat, N_THERMO) float64 — ``sph_server.heat.enthalpy.thermo_params_table``
    p_ambient : float, Pa
    cone_angle_rad : float — scan-cone apex angle of the surface test (paper: 60°)
    mode : "increment" (default: Δt-consistent, docs/recoil_dt_study.md) or "eq4" (the
        paper's eq. 4 as written, whose pressure grows as 1/Δt)
    area : "particle" (default) or "spot" — A of eqs. 2 and 5 and where the pressure acts
        (module docstring)
    spot_radius_m : float, m — the laser spot radius; needed for ``area = "spot"``
    reach_m : float, m, or None — ``[physics] recoil_reach_m`` (module docstring): the receivers
        within reach_m, weighted by W(r, reach_m / 2); None (default): within 2h, by W(r, h).
        Only with ``area = "particle"``.

    Attributes
    ----------
    radius_search_always : bool — take the receivers from the radius search even where the
        neighbour list reaches (reach_m ≤ 2h); False (default). For tests of the search.
    """

    name = "recoil_pressure"

    def __init__(self, materials, thermo, p_ambient=101325.0, cone_angle_rad=np.pi / 3, mode="increment",
                 area="particle", spot_radius_m=None, reach_m=None):
        if mode not in ("eq4", "increment"):
            raise ValueError(f"recoil mode must be 'eq4' or 'increment', got {mode!r}")
        if area not in ("particle", "spot"):
            raise ValueError(f"recoil area must be 'particle' or 'spot', got {area!r}")
        if area == "spot":
            recoil_area("spot", 3, 1.0, spot_radius_m)  # checks the radius
        self.reach_m = check_reach(reach_m)
        if self.reach_m is not None and area != "particle":
            raise ValueError(f"recoil_reach_m applies to recoil area 'particle', not {area!r}")
        self.radius_search_always = False
        self.thermo = np.ascontiguousarray(thermo)
        self.recoil = np.stack([recoil_params(m, p_ambient) for m in materials])
        self.cone = float(cone_angle_rad)
        self.mode_increment = mode == "increment"
        self.area_mode = area
        self.spot_radius_m = spot_radius_m
        self.T_surface = np.zeros(0)
        self.p_recoil = np.zeros(0)
        self.p_evap = np.zeros(0)
        self.last_force_N = 0.0
        self.last_vapour_kg_s = 0.0
        self.unconverged = 0  # evaluations where eq. 5 had no root (Q_s beyond the model)

    def _resize(self, n):
        if self.p_recoil.shape[0] != n:
            self.T_surface = np.zeros(n)
            self.p_recoil = np.zeros(n)
            self.p_evap = np.zeros(n)

    def on_permute(self, order):
        for name in ("T_surface", "p_recoil", "p_evap"):
            arr = getattr(self, name)
            if arr.shape[0] > int(np.max(order, initial=-1)):
                setattr(self, name, arr[order])

    def after_step(self, sim):
        """Per-step hook of the runner (nothing to keep: the rate form is stateless).

        The arrays of the last evaluation are kept for the frames: with symmetry planes they
        hold ``n_real + g`` rows (the ghosts' after the real ones) while ``sim.particles.n``
        is ``n_real`` after the step, so they are reallocated only when they are too short
        (reallocating whenever the length differs zeroed them after every step of a run with
        symmetry planes, and every frame of the quarter-plate welds showed no recoil)."""
        if self.p_recoil.shape[0] < sim.particles.n:
            self._resize(sim.particles.n)

    def area(self, sim) -> float:
        """A of eqs. 2 and 5 for this simulation (m², or m per unit depth in 2D)."""
        return recoil_area(self.area_mode, sim.dim, sim.dx, self.spot_radius_m)

    def add_rates(self, sim, a, dh):
        p = sim.particles
        n = p.n
        self._resize(n)
        self.p_recoil[:] = 0.0
        self.p_evap[:] = 0.0
        self.T_surface[:] = 0.0
        self.last_force_N = 0.0
        self.last_vapour_kg_s = 0.0
        if n == 0 or dh is None or (not self.mode_increment and sim.dt <= 0.0):
            return
        cand = np.zeros(n, dtype=np.bool_)
        if _candidates(p.h, dh, p.phase, sim.mobile, p.material, self.thermo, self.mode_increment,
                       cand) == 0:
            return
        n_real = getattr(sim, "n_real", n)
        gh = sim.ghosts if n_real < n else None
        if gh is not None:  # symmetry ghosts: their rates are their sources', not evaluated here
            cand[n_real:] = False
            if not cand.any():   # only ghost rows passed: no real particle evaporates
                return
        A = self.area(sim)
        spot = self.area_mode == "spot"
        # the surface layer in reach of the candidates: classify it together with them
        reach = np.zeros(n, dtype=np.bool_)
        cand_idx = np.flatnonzero(cand)
        pairs = None
        if self.reach_m is not None:
            h_w = 0.5 * self.reach_m
            w_norm = kernel_sigma(h_w, sim.dim, sim.kernel)
        else:
            h_w, w_norm = sim.h, sim.w_norm
        if spot:
            radius = math.sqrt(A / math.pi) if sim.dim == 3 else 0.5 * A
            lo = p.x[cand_idx].min(axis=0) - radius
            hi = p.x[cand_idx].max(axis=0) + radius
            sel = np.flatnonzero(np.all((p.x > lo) & (p.x < hi), axis=1) & (sim.mobile != 0))
            _mark_reach_radius(cand_idx, sel, p.x, radius, reach)
            reach |= cand
        elif self.reach_m is not None and (self.reach_m > sim.support or self.radius_search_always):
            pairs = self._reach_pairs(sim, cand_idx, n_real, gh)
            reach[pairs[1]] = True
            reach |= cand
        else:
            _mark_reach_csr(cand, sim.mobile, sim.nbr_start, sim.nbr_idx, reach)
        if gh is not None:
            # a ghost in reach stands for its source (whose row holds the neighbours): classify
            # the source, then mirror its surface state onto the ghost
            reach[gh.src[reach[n_real:n_real + gh.n_ghost]]] = True
            reach[n_real:] = False
        is_surface = np.zeros(n, dtype=np.bool_)
        normal = np.zeros((n, sim.dim))
        detect_surface_kernel(p.x, sim.nbr_start, sim.nbr_idx, sim.support, self.cone, reach,
                              is_surface, normal)
        if gh is not None:
            gh.copy_scalar(is_surface)
            gh.copy_vector(normal)
        recv = is_surface & (sim.mobile != 0) & np.any(normal != 0.0, axis=1)
        q_s = np.empty(cand_idx.size)
        F = np.empty(cand_idx.size)
        self.unconverged += _sources(cand_idx, is_surface, normal, p.h, dh, p.m, p.material,
                                     self.thermo, self.recoil, A, max(sim.dt, 1e-300),
                                     self.mode_increment, q_s, F, self.T_surface, self.p_evap)
        area_lattice = sim.dx ** (sim.dim - 1)
        # with symmetry planes the share a real candidate gives a ghost receiver is, mirrored,
        # the share the candidate's mirror image gives the ghost's source: fold it back
        a_out = a if gh is None else np.zeros_like(a)
        if spot:
            _spread_tophat(cand_idx, F, np.flatnonzero(recv), normal, p.x, p.m, p.rho, radius,
                           area_lattice, a_out, self.p_recoil)
        elif pairs is not None:
            _spread_pairs(cand_idx, F, *pairs, recv, normal, p.x, p.m, p.rho, h_w, w_norm,
                          sim.kernel, area_lattice, a_out, self.p_recoil)
        else:
            _spread_kernel(cand_idx, F, recv, normal, p.x, p.m, p.rho, sim.nbr_start, sim.nbr_idx,
                           h_w, w_norm, sim.kernel, area_lattice, a_out, self.p_recoil)
        if gh is not None:
            g = gh.n_ghost
            np.add.at(a_out, gh.src, a_out[n_real:n_real + g] * gh.sign)
            np.add.at(self.p_recoil, gh.src, self.p_recoil[n_real:n_real + g])
            a[:n_real] += a_out[:n_real]
        self.last_force_N = float(F.sum())
        hv = self.thermo[p.material[cand_idx], H_V]
        self.last_vapour_kg_s = float(np.sum(q_s / hv))

    def _reach_pairs(self, sim, cand_idx, n_real, gh):
        """The (candidate, receiver, image) pairs within reach_m, for :func:`_spread_pairs`.

        Receivers are real mobile rows j with |x_i − σ x_j| < reach_m for some image σ of the
        symmetry planes (the identity only without planes), i.e. x_j within reach_m of σ x_i.
        Returns (pair_start (nc+1,) int64, pair_j int64, pair_img int64, signs (M, dim))."""
        x = sim.particles.x
        dim = sim.dim
        R = self.reach_m
        signs = image_signs(gh.axes, dim) if gh is not None else np.ones((1, dim))
        nc = cand_idx.size
        img = (signs[:, None, :] * x[cand_idx][None, :, :]).reshape(-1, dim)  # image-major
        lo = img.min(axis=0) - R
        hi = img.max(axis=0) + R
        xr = x[:n_real]
        sel = np.flatnonzero(np.all((xr > lo) & (xr < hi), axis=1) & (sim.mobile[:n_real] != 0))
        hits = cKDTree(xr[sel]).query_ball_point(img, R)
        starts = [0]
        js, ims = [], []
        for k in range(nc):
            for s in range(signs.shape[0]):
                found = np.sort(np.asarray(hits[s * nc + k], dtype=np.int64))
                js.append(sel[found])
                ims.append(np.full(found.size, s, dtype=np.int64))
            starts.append(starts[-1] + sum(a.size for a in js[-signs.shape[0]:]))
        pair_j = np.concatenate(js) if js else np.zeros(0, dtype=np.int64)
        pair_img = np.concatenate(ims) if ims else np.zeros(0, dtype=np.int64)
        return (np.asarray(starts, dtype=np.int64), pair_j.astype(np.int64),
                pair_img, np.ascontiguousarray(signs))
