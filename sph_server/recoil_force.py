"""Recoil pressure as a surface pressure on the melt (paper §2.2, last paragraph).

Which particles evaporate, and how much
---------------------------------------
A liquid particle i whose enthalpy is in the evaporation range (h_ev0 ≤ h_i < h_ev1) and
that lies on the free surface (cover-vector test, paper eqs. 11–12, outward unit normal
n̂_i) spends the power Q_s,i in evaporation, from eq. 4

    Q_s,i = (h_i − h_ev0) m_i / Δt                          (``mode = "eq4"``, the paper's)

or, by default (``mode = "increment"``), from the power that flows into the evaporation range
now, Q_s,i = m_i max(dh_i/dt, 0) — the continuous form of
``sph_server.recoil.evaporation_power_increment``. The paper's form makes p_s grow as 1/Δt
at a fixed excess enthalpy (docs/recoil_dt_study.md); the rate form gives the reference
T_s, p_s at every Δt for a particle absorbing a given power. (With ``[physics] evaporation =
"mass_flux"`` the vapour leaves after every step and h is back at h_ev0, so eq. 4's excess is
the step's own and the two forms agree to O(Δt).) Evaporating particles that are not on the
surface get no recoil (their vapour has nowhere to go).

The pressure (eqs. 5 and 2) and the area A
------------------------------------------
T_s,i from eq. 5 and p_s,i from eq. 2 (``sph_server.recoil.surface_state_kernel``) with the
vapour mass flux ṁ_i = Q_s,i/(A H_v) over the area A chosen by ``area``
(``[physics] recoil_area``):

* ``"particle"`` (default): A = dx^(dim−1), the surface patch one particle stands for. The
  vapour of particle i leaves through its own patch, so ṁ_i is the local mass flux — the one
  ``sph_server.phase_change.evaporate_mass`` removes from the particle — and eq. 5 gives the
  local surface temperature (Chen & Wang 2001 closure applied pointwise; physics_data.md
  §3.2). It does not depend on the spot, and refining dx keeps ṁ the flux per m².
* ``"spot"``: A = π r_spot² (3D; 2 r_spot per unit depth in 2D), r_spot = spot_diameter/2 —
  the paper's words "A is the area of the laser spot at the surface" (eq. 2). Chen & Wang's
  closure is for the whole spot's Q_s; with the paper's per-particle Q_s (eq. 4) it gives
  each particle's share of the spot-mean pressure, and ṁ is the spot-mean flux of that
  particle's vapour: T_s stays near T_v and p_s,i ∝ Q_s,i / A_spot.

The default is ``"particle"``: it is the choice whose mass flux is the one that leaves the
melt (item 3 of issue 11) and whose T_s does not change with the spot size, while ``"spot"``
is kept for the paper-literal reading. Both give the same total force to within the √T_s
of the vapour's speed: F_i = p_s,i A = (Q_s,i/H_v) √(π k_B T_s,i/(2 m_v)), the momentum
flux of the vapour mass flux Q_s,i/H_v.

Where the pressure acts: the surface layer around the evaporating region
--------------------------------------------------------------------------
The force F_i = p_s,i A of each evaporating surface particle is the integral of its pressure
over the area A; it is spread over the liquid surface particles j in reach of i (the
receivers, i itself among them) along their own inward normal:

    f_j = F_i w_ij V_j / Σ_k w_ik V_k,        a_j += −f_j n̂_j / m_j,

* ``"particle"``: w_ij = W(|x_i − x_j|, h), the SPH kernel, over the surface particles within
  its support 2h — the pressure field smoothed by the kernel like any SPH field;
* ``"spot"``: w_ij = 1 over the surface particles within r_A = sqrt(A/π) (3D; A/2 in 2D) of
  i — the area A the pressure acts on.

Σ_j f_j = F_i exactly, so the force on the melt is Σ_i p_s,i A = ∫ p_s dA (along the normals);
the volume weights V_j = m_j/ρ_j (as the heat sources' ζ_s = Σ V_j, paper eq. 10) give every
receiver of one source the same acceleration F_i w_ij/(ρ_j Σ_k w_ik V_k) whatever its mass —
a particle shrinking by evaporation takes a shrinking share. Receivers are liquid (``mobile``)
particles on the surface with a nonzero normal. For a flat surface under a uniform flux the
pressure on every receiver away from the region's edge is p_s (tests/physics/
test_recoil_force.py).

Outputs per particle (for frames): ``p_recoil`` (Pa) — the pressure acting on particle j,
Σ f_j / dx^(dim−1); ``p_evap`` (Pa) — eq. 2's p_s,i of an evaporating particle; ``T_surface``
(K) — its T_s. ``last_force_N`` and ``last_vapour_kg_s`` are Σ_i F_i and Σ_i Q_s,i/H_v of the
last evaluation. Δt in eq. 4 (``mode = "eq4"`` only) is the length of the previous step
(``sim.dt``); at the first step eq. 4 applies no recoil.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sph_server.enthalpy import H_EV0, H_V
from sph_server.kernels import distance2, kernel_w
from sph_server.recoil import recoil_params, surface_state_kernel
from sph_server.surface_detection import detect_surface_kernel

#: a receiver's normal must lie within 60° of the evaporating particle's (the same face)
FACING_COS = 0.5


@njit(cache=True)
def _candidates(h, dh, phase, mobile, material, thermo, mode_increment, out):
    """out[i] = mobile liquid particle on the evaporation plateau that evaporates now."""
    n = 0
    for i in range(h.shape[0]):
        p = thermo[material[i]]
        ok = mobile[i] != 0 and phase[i] == 1 and p[H_EV0] <= h[i] < p[H_EV0] + p[H_V]
        if ok:
            ok = dh[i] > 0.0 if mode_increment else h[i] > p[H_EV0]
        out[i] = ok
        if ok:
            n += 1
    return n


@njit(cache=True)
def _mark_reach_csr(cand, mobile, nbr_start, nbr_idx, out):
    """out = cand ∪ mobile neighbours (in the list) of cand."""
    for i in range(cand.shape[0]):
        if cand[i]:
            out[i] = True
            for k in range(nbr_start[i], nbr_start[i + 1]):
                j = nbr_idx[k]
                if mobile[j] != 0:
                    out[j] = True


@njit(cache=True)
def _mark_reach_radius(cand_idx, sel, x, radius, out):
    """out[j] = True for j in sel within radius of some cand_idx particle (brute force)."""
    r2max = radius * radius
    for q in range(sel.shape[0]):
        j = sel[q]
        for k in range(cand_idx.shape[0]):
            i = cand_idx[k]
            r2 = distance2(x, i, x, j)
            if r2 < r2max:
                out[j] = True
                break


@njit(cache=True)
def _sources(idx, is_surface, normal, h, dh, m, material, thermo, recoil, area, dt, mode_increment,
             q_out, F_out, T_out, p_out):
    """Eq. 4 (or its rate form) → eqs. 5, 2 for the candidate particles idx.

    q_out[k] (W), F_out[k] = p_s A (N); 0 where idx[k] is not on the surface or has no
    normal. Returns the number of evaluations where eq. 5 had no root."""
    q = np.empty(1)
    ar = np.empty(1)
    ts = np.empty(1)
    ps = np.empty(1)
    cv = np.empty(1, dtype=np.bool_)
    dim = normal.shape[1]
    n_unconverged = 0
    for k in range(idx.shape[0]):
        i = idx[k]
        q_out[k] = 0.0
        F_out[k] = 0.0
        nn = 0.0
        for d in range(dim):
            nn += normal[i, d] * normal[i, d]
        if not is_surface[i] or nn == 0.0:
            continue
        mat = material[i]
        hv = thermo[mat, H_V]
        h0 = thermo[mat, H_EV0]
        if mode_increment:
            q[0] = m[i] * max(dh[i], 0.0)
        else:
            q[0] = min(h[i] - h0, hv) * m[i] / dt
        if q[0] <= 0.0:
            continue
        ar[0] = area
        surface_state_kernel(q, ar, recoil[mat], ts, ps, cv)
        if not cv[0]:
            n_unconverged += 1
        q_out[k] = q[0]
        F_out[k] = ps[0] * area
        T_out[i] = ts[0]
        p_out[i] = ps[0]
    return n_unconverged


@njit(cache=True)
def _facing(normal, i, j):
    """n̂_i · n̂_j > cos 60°: j's surface faces the same way as i's."""
    c = 0.0
    for d in range(normal.shape[1]):
        c += normal[i, d] * normal[j, d]
    return c > FACING_COS


@njit(cache=True)
def _spread_kernel(idx, F, recv, normal, x, m, rho, nbr_start, nbr_idx, h, sigma, kernel,
                   area_lattice, a, p_out):
    """f_j = F_i W_ij V_j / Σ_k W_ik V_k over receivers j ∈ {i} ∪ list neighbours within 2h
    whose surface faces the same way (:func:`_facing`)."""
    dim = x.shape[1]
    for k in range(idx.shape[0]):
        if F[k] <= 0.0:
            continue
        i = idx[k]
        S = kernel_w(0.0, h, sigma, kernel) * m[i] / rho[i]
        for q in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[q]
            if recv[j] and _facing(normal, i, j):
                r2 = distance2(x, i, x, j)
                S += kernel_w(math.sqrt(r2), h, sigma, kernel) * m[j] / rho[j]
        c = F[k] / S
        f = c * kernel_w(0.0, h, sigma, kernel) * m[i] / rho[i]
        for d in range(dim):
            a[i, d] -= f / m[i] * normal[i, d]
        p_out[i] += f / area_lattice
        for q in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[q]
            if recv[j] and _facing(normal, i, j):
                r2 = distance2(x, i, x, j)
                f = c * kernel_w(math.sqrt(r2), h, sigma, kernel) * m[j] / rho[j]
                if f > 0.0:
                    for d in range(dim):
                        a[j, d] -= f / m[j] * normal[j, d]
                    p_out[j] += f / area_lattice


@njit(cache=True)
def _spread_tophat(idx, F, recv_idx, normal, x, m, rho, radius, area_lattice, a, p_out):
    """f_j = F_i V_j / Σ_k V_k over the receivers recv_idx within radius of i (i among them)."""
    dim = x.shape[1]
    r2max = radius * radius
    for k in range(idx.shape[0]):
        if F[k] <= 0.0:
            continue
        i = idx[k]
        S = 0.0
        for q in range(recv_idx.shape[0]):
            j = recv_idx[q]
            r2 = distance2(x, i, x, j)
            if r2 < r2max and _facing(normal, i, j):
                S += m[j] / rho[j]
        c = F[k] / S
        for q in range(recv_idx.shape[0]):
            j = recv_idx[q]
            r2 = distance2(x, i, x, j)
            if r2 < r2max and _facing(normal, i, j):
                f = c * m[j] / rho[j]
                for d in range(dim):
                    a[j, d] -= f / m[j] * normal[j, d]
                p_out[j] += f / area_lattice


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
    thermo : (n_mat, N_THERMO) float64 — ``sph_server.enthalpy.thermo_params_table``
    p_ambient : float, Pa
    cone_angle_rad : float — scan-cone apex angle of the surface test (paper: 60°)
    mode : "increment" (default: Δt-consistent, docs/recoil_dt_study.md) or "eq4" (the
        paper's eq. 4 as written, whose pressure grows as 1/Δt)
    area : "particle" (default) or "spot" — A of eqs. 2 and 5 and where the pressure acts
        (module docstring)
    spot_radius_m : float, m — the laser spot radius; needed for ``area = "spot"``
    """

    name = "recoil_pressure"

    def __init__(self, materials, thermo, p_ambient=101325.0, cone_angle_rad=np.pi / 3, mode="increment",
                 area="particle", spot_radius_m=None):
        if mode not in ("eq4", "increment"):
            raise ValueError(f"recoil mode must be 'eq4' or 'increment', got {mode!r}")
        if area not in ("particle", "spot"):
            raise ValueError(f"recoil area must be 'particle' or 'spot', got {area!r}")
        if area == "spot":
            recoil_area("spot", 3, 1.0, spot_radius_m)  # checks the radius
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
        """Per-step hook of the runner (nothing to keep: the rate form is stateless)."""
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
        A = self.area(sim)
        spot = self.area_mode == "spot"
        # the surface layer in reach of the candidates: classify it together with them
        reach = np.zeros(n, dtype=np.bool_)
        cand_idx = np.flatnonzero(cand)
        if spot:
            radius = math.sqrt(A / math.pi) if sim.dim == 3 else 0.5 * A
            lo = p.x[cand_idx].min(axis=0) - radius
            hi = p.x[cand_idx].max(axis=0) + radius
            sel = np.flatnonzero(np.all((p.x > lo) & (p.x < hi), axis=1) & (sim.mobile != 0))
            _mark_reach_radius(cand_idx, sel, p.x, radius, reach)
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
        else:
            _spread_kernel(cand_idx, F, recv, normal, p.x, p.m, p.rho, sim.nbr_start, sim.nbr_idx,
                           sim.h, sim.sigma, sim.kernel, area_lattice, a_out, self.p_recoil)
        if gh is not None:
            g = gh.n_ghost
            np.add.at(a_out, gh.src, a_out[n_real:n_real + g] * gh.sign)
            np.add.at(self.p_recoil, gh.src, self.p_recoil[n_real:n_real + g])
            a[:n_real] += a_out[:n_real]
        self.last_force_N = float(F.sum())
        hv = self.thermo[p.material[cand_idx], H_V]
        self.last_vapour_kg_s = float(np.sum(q_s / hv))
