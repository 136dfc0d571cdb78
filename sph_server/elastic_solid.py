"""Thermo-elastic solid SPH (Gray, Monaghan & Swift 2001) with a standalone integrator.

State per particle: position x, velocity v, density rho, deviatoric stress S (dim x dim,
symmetric, traceless) and temperature T.  With ``V_j = m_j / rho_j``,
``grad_i W_ij = F_ij x_ij`` (``F = (1/r) dW/dr``), ``v_ji = v_j - v_i``:

* velocity gradient [GMS01, eq. (3.5)] with the kernel-gradient correction [BonetLok99]:
  ``L_i = [sum_j V_j v_ji (x) grad_i W_ij] M_i^-1``, ``M_i = -sum_j V_j F_ij x_ji (x) x_ji``
  (exact for a linear velocity field, also at a free surface);
* continuity ``drho_i/dt = -rho_i tr(L_i)`` (the plain sum of [GMS01, eq. (3.3)] misses the
  absent neighbours at a free surface, and a heated free block then over-expands by ~20 %);
* strain rate ``e = (L + L^T)/2``, rotation rate ``Omega = (L - L^T)/2``;
* Hooke with the Jaumann rate [GMS01, eq. (2.6)]:
  ``dS/dt = 2 mu (e - tr(e)/dim I) + S Omega^T + Omega S``;
* pressure from a linear equation of state whose reference density carries the
  thermal strain (this module's choice for alpha (T - T_ref)):
  ``p = c^2 (rho - rho_ref(T))``, ``rho_ref = rho0 / (1 + alpha_lin (T - T_ref))^dim``,
  ``c^2 = K / rho0`` — so a free body at uniform T relaxes to p = 0 at exactly
  ``L = L0 (1 + alpha_lin (T - T_ref))`` in every direction, and a constrained one feels
  the isotropic thermal stress ``-dim K alpha_lin (T - T_ref)`` to first order
  (= -3 K alpha dT in 3D [Timoshenko, eq. for thermal stress]);
* momentum [GMS01, eq. (3.1)] with ``sigma = -p I + S``, artificial viscosity Pi_ij
  [Monaghan92, eq. (4.1)] and the artificial stress against the tensile instability
  [GMS01, eqs. (4.1)-(4.4); Monaghan00]:
  ``dv_i/dt = sum_j m_j (sigma_i/rho_i^2 + sigma_j/rho_j^2 - Pi_ij I
  + f_ij^n (R_i + R_j)) . grad_i W_ij``,
  ``f_ij = W(r_ij)/W(dp)`` (dp the initial spacing), ``R_i`` = ``-eps sigma'_aa/rho_i^2``
  for each tensile principal stress ``sigma'_aa > 0`` (0 otherwise), rotated back from
  the principal frame; ``eps = 0.3``, ``n = 4`` [GMS01, sect. 4].

Moduli from E and nu: 3D ``K = E/(3(1 - 2 nu))``; 2D is **plane stress** (a thin plate,
the usual model of a 2D section that is free to expand out of plane):
``K = E/(2(1 - nu))``, so the in-plane Young's modulus is E and free thermal expansion is
alpha dT; ``mu = E/(2(1 + nu))`` in both.  Longitudinal waves in a thin bar travel at
``sqrt(E/rho)``, which the tests check.

Why standalone: the core's ``Simulation`` moves only liquid particles (its ``mobile``
mask is kind 0 and phase liquid) and evolves no per-term state, so solid particles there
are fixed and only conduct.  :class:`ElasticSolid` integrates the solid on its own with
the core's kernels and neighbour list (velocity Verlet with a predicted rate evaluation,
as ``sph_server.integrator``).  Coupling it into ``Simulation`` needs a hook for extra
state (S) and a mobile mask that includes solids (reported with the work).

References
----------
[GMS01] J.P. Gray, J.J. Monaghan, R.P. Swift, Comput. Methods Appl. Mech. Engrg. 190
    (2001) 6641.
[Monaghan00] J.J. Monaghan, J. Comput. Phys. 159 (2000) 290.
[Monaghan92] J.J. Monaghan, Annu. Rev. Astron. Astrophys. 30 (1992) 543.
[BonetLok99] J. Bonet, T.-S.L. Lok, Comput. Methods Appl. Mech. Engrg. 180 (1999) 97.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from sph_server.kernels import SUPPORT_FACTOR, kernel_code, kernel_dw_over_r, kernel_sigma, kernel_w
from sph_server.neighbours import build_cell_list


def elastic_moduli(E, nu, dim):
    """(K, mu) in Pa: bulk modulus (plane stress in 2D) and shear modulus."""
    if not E > 0:
        raise ValueError(f"Young's modulus E must be > 0 Pa, got {E}")
    if not -1.0 < nu < 0.5:
        raise ValueError(f"Poisson ratio nu must be in (-1, 0.5), got {nu}")
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim}")
    mu = E / (2.0 * (1.0 + nu))
    K = E / (3.0 * (1.0 - 2.0 * nu)) if dim == 3 else E / (2.0 * (1.0 - nu))
    return K, mu


@njit(cache=True, parallel=True)
def elastic_stress(rho, S, T, rho0, c2, alpha_lin, T_ref, eps_as, out_p, out_sig, out_R):
    """Pressure, total stress and artificial stress of every particle.

    rho : (n,) float64 kg/m^3;  S : (n, dim, dim) float64 Pa;  T : (n,) float64 K.
    rho0 : kg/m^3;  c2 : m^2/s^2 (K/rho0);  alpha_lin : 1/K;  T_ref : K;  eps_as : -.
    out_p : (n,) Pa;  out_sig : (n, dim, dim) Pa (-p I + S);
    out_R : (n, dim, dim) Pa m^6/kg^2 — artificial stress R_i (GMS01 eqs. 4.1-4.3).
    """
    n = rho.shape[0]
    dim = S.shape[1]
    for i in prange(n):
        rho_ref = rho0 / (1.0 + alpha_lin * (T[i] - T_ref)) ** dim
        p = c2 * (rho[i] - rho_ref)
        out_p[i] = p
        sig = np.empty((dim, dim))
        for a in range(dim):
            for b in range(dim):
                sig[a, b] = S[i, a, b]
            sig[a, a] -= p
        for a in range(dim):
            for b in range(dim):
                out_sig[i, a, b] = sig[a, b]
                out_R[i, a, b] = 0.0
        if eps_as <= 0.0:
            continue
        vals, vecs = np.linalg.eigh(sig)
        inv_r2 = 1.0 / (rho[i] * rho[i])
        for k in range(dim):
            if vals[k] > 0.0:
                rk = -eps_as * vals[k] * inv_r2
                for a in range(dim):
                    for b in range(dim):
                        out_R[i, a, b] += rk * vecs[a, k] * vecs[b, k]


@njit(cache=True, parallel=True)
def elastic_rates(x, v, m, rho, S, sig, R, fixed, nbr_start, nbr_idx, h, kernel, sigma,
                  shear_mod, c_sound, alpha_av, n_as, w_dp, out_a, out_drho, out_dS):
    """Rates of the elastic solid (module docstring formulas) for every free particle.

    x, v : (n, dim) float64 m, m/s;  m, rho : (n,) float64 kg, kg/m^3;
    S, sig, R : (n, dim, dim) float64 — deviatoric stress, total stress, artificial stress;
    fixed : (n,) int8 — 1: held in place (rates zero, still a neighbour);
    nbr_start (n+1,) int64, nbr_idx (nnz,) int32;  h m;  kernel int;  sigma kernel norm.;
    shear_mod : Pa;  c_sound : m/s (for Pi_ij);  alpha_av : -;  n_as : exponent n;
    w_dp : W(dp), 1/m^dim.
    out_a : (n, dim) m/s^2;  out_drho : (n,) kg/(m^3 s);  out_dS : (n, dim, dim) Pa/s.
    """
    n, dim = x.shape
    r2max = 4.0 * h * h
    eta2 = 0.01 * h * h
    for i in prange(n):
        for a in range(dim):
            out_a[i, a] = 0.0
            for b in range(dim):
                out_dS[i, a, b] = 0.0
        out_drho[i] = 0.0
        if fixed[i]:
            continue
        Lg = np.zeros((dim, dim))
        Mc = np.zeros((dim, dim))
        acc = np.zeros(dim)
        drho = 0.0
        ri2 = 1.0 / (rho[i] * rho[i])
        xij = np.empty(dim)
        for kk in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[kk]
            r2 = 0.0
            vdotx = 0.0
            for d in range(dim):
                xij[d] = x[i, d] - x[j, d]
                r2 += xij[d] * xij[d]
                vdotx += (v[i, d] - v[j, d]) * xij[d]
            if r2 >= r2max:
                continue
            r = math.sqrt(r2)
            F = kernel_dw_over_r(r, h, sigma, kernel)
            drho += m[j] * vdotx * F
            Vj = m[j] / rho[j]
            for a in range(dim):
                for b in range(dim):
                    Lg[a, b] += Vj * (v[j, a] - v[i, a]) * F * xij[b]
                    Mc[a, b] -= Vj * F * xij[a] * xij[b]
            pi_ij = 0.0
            if alpha_av > 0.0 and vdotx < 0.0:
                mu_ij = h * vdotx / (r2 + eta2)
                pi_ij = -alpha_av * c_sound * mu_ij / (0.5 * (rho[i] + rho[j]))
            fn = 0.0
            if n_as > 0.0:
                fn = (kernel_w(r, h, sigma, kernel) / w_dp) ** n_as
            rj2 = 1.0 / (rho[j] * rho[j])
            for a in range(dim):
                s = 0.0
                for b in range(dim):
                    tab = sig[i, a, b] * ri2 + sig[j, a, b] * rj2 + fn * (R[i, a, b] + R[j, a, b])
                    if a == b:
                        tab -= pi_ij
                    s += tab * F * xij[b]
                acc[a] += m[j] * s
        # kernel-gradient correction [BonetLok99]: L = Lg M^-1, exact for linear v also
        # at a free surface, where the plain sums miss the absent neighbours
        det = np.linalg.det(Mc)
        if abs(det) > 1e-3 * abs(Mc[0, 0] * Mc[dim - 1, dim - 1]) and det != 0.0:
            Lg = Lg @ np.linalg.inv(Mc)
        for a in range(dim):
            out_a[i, a] = acc[a]
        tr = 0.0
        for a in range(dim):
            tr += Lg[a, a]
        for a in range(dim):
            for b in range(dim):
                e_ab = 0.5 * (Lg[a, b] + Lg[b, a])
                if a == b:
                    e_ab -= tr / dim
                rot = 0.0
                for c in range(dim):
                    om_bc = 0.5 * (Lg[b, c] - Lg[c, b])
                    om_ac = 0.5 * (Lg[a, c] - Lg[c, a])
                    rot += S[i, a, c] * om_bc + om_ac * S[i, c, b]
                out_dS[i, a, b] = 2.0 * shear_mod * e_ab + rot
        out_drho[i] = -rho[i] * tr


class ElasticSolid:
    """Standalone thermo-elastic SPH solid (formulas in the module docstring).

    Parameters
    ----------
    x : (n, dim) float64, m — initial positions (a lattice of spacing dx).
    dx : float, m — initial spacing (particle volume dx^dim, and dp of the artificial stress).
    rho0 : float, kg/m^3 — density at T_ref, stress free.
    E, nu : Pa, - — Young's modulus, Poisson ratio (2D: plane stress).
    alpha_lin : float, 1/K — linear thermal expansion;  T_ref : K — stress-free temperature.
    T : float or (n,) float64, K — temperature (set ``solid.T`` to change it).
    h_over_dx : smoothing length ratio (1.3);  kernel : "wendland_c2" or "cubic_spline".
    alpha_av : artificial viscosity coefficient (GMS01 use 1; default 0.5).
    eps_as, n_as : artificial stress (0.3, 4; eps_as = 0 switches it off).
    cfl : dt = cfl h / (c_p + |v|max), c_p = sqrt((K + 2 mu (1 - 1/dim))/rho0).
    fixed : (n,) bool or None — particles held in place (clamps).

    Attributes: ``x, v (n, dim)``, ``rho, T, p (n,)``, ``S (n, dim, dim)``, ``t`` (s).
    """

    def __init__(self, x, dx, rho0, E, nu, alpha_lin=0.0, T_ref=300.0, T=300.0, *,
                 h_over_dx=1.3, kernel="wendland_c2", alpha_av=0.5, eps_as=0.3, n_as=4.0,
                 cfl=0.3, fixed=None, skin_factor=0.1):
        x = np.array(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] not in (2, 3):
            raise ValueError(f"x must have shape (n, 2) or (n, 3), got {x.shape}")
        if not dx > 0 or not rho0 > 0:
            raise ValueError(f"dx and rho0 must be > 0, got dx={dx}, rho0={rho0}")
        if alpha_lin < 0:
            raise ValueError(f"alpha_lin must be >= 0 1/K, got {alpha_lin}")
        n, dim = x.shape
        self.dim = dim
        self.K, self.mu = elastic_moduli(E, nu, dim)
        self.E, self.nu = float(E), float(nu)
        self.rho0 = float(rho0)
        self.c2 = self.K / self.rho0
        self.c_p = math.sqrt((self.K + 2.0 * self.mu * (1.0 - 1.0 / dim)) / self.rho0)
        self.alpha_lin, self.T_ref = float(alpha_lin), float(T_ref)
        self.h = h_over_dx * dx
        self.kernel = kernel_code(kernel)
        self.sigma = kernel_sigma(self.h, dim, self.kernel)
        self.w_dp = kernel_w(dx, self.h, self.sigma, self.kernel)
        self.alpha_av, self.eps_as, self.n_as, self.cfl = alpha_av, eps_as, n_as, cfl
        self.skin = skin_factor * SUPPORT_FACTOR * self.h
        self.x = x
        self.v = np.zeros((n, dim))
        self.m = np.full(n, rho0 * dx ** dim)
        self.rho = np.full(n, rho0)
        self.S = np.zeros((n, dim, dim))
        self.T = np.broadcast_to(np.asarray(T, dtype=np.float64), (n,)).copy()
        self.fixed = (np.zeros(n, dtype=np.int8) if fixed is None
                      else np.asarray(fixed, dtype=bool).astype(np.int8))
        self.p = np.zeros(n)
        self._sig = np.zeros((n, dim, dim))
        self._R = np.zeros((n, dim, dim))
        self.a = np.zeros((n, dim))
        self.drho = np.zeros(n)
        self.dS = np.zeros((n, dim, dim))
        self._a1 = np.zeros_like(self.a)
        self._drho1 = np.zeros_like(self.drho)
        self._dS1 = np.zeros_like(self.dS)
        self.t = 0.0
        self._rebuild()
        self._rates(self.a, self.drho, self.dS)

    def _rebuild(self):
        self.nbr_start, self.nbr_idx = build_cell_list(self.x, SUPPORT_FACTOR * self.h + self.skin)
        self._x_built = self.x.copy()

    def _rates(self, a, drho, dS):
        elastic_stress(self.rho, self.S, self.T, self.rho0, self.c2, self.alpha_lin,
                       self.T_ref, self.eps_as, self.p, self._sig, self._R)
        elastic_rates(self.x, self.v, self.m, self.rho, self.S, self._sig, self._R,
                      self.fixed, self.nbr_start, self.nbr_idx, self.h, self.kernel,
                      self.sigma, self.mu, self.c_p, self.alpha_av, self.n_as, self.w_dp,
                      a, drho, dS)

    def dt_limit(self) -> float:
        """Acoustic limit cfl h / (c_p + |v|max), s."""
        vmax = float(np.sqrt(np.max(np.einsum("ij,ij->i", self.v, self.v)))) if len(self.v) else 0.0
        return self.cfl * self.h / (self.c_p + vmax)

    def step(self, dt=None) -> float:
        """One velocity-Verlet step (predict, evaluate, correct); returns dt (s)."""
        dt = self.dt_limit() if dt is None else float(dt)
        free = (self.fixed == 0)[:, None]
        disp = np.max(np.linalg.norm(self.x - self._x_built, axis=1))
        if disp > 0.5 * self.skin:
            self._rebuild()
            self._rates(self.a, self.drho, self.dS)
        v0, rho0, S0 = self.v.copy(), self.rho.copy(), self.S.copy()
        self.x += free * (dt * self.v + 0.5 * dt * dt * self.a)
        self.v += free * (dt * self.a)
        self.rho += dt * self.drho
        self.S += dt * self.dS
        self._rates(self._a1, self._drho1, self._dS1)
        self.v[:] = v0 + free * (0.5 * dt * (self.a + self._a1))
        self.rho[:] = rho0 + 0.5 * dt * (self.drho + self._drho1)
        self.S[:] = S0 + 0.5 * dt * (self.dS + self._dS1)
        self.a, self._a1 = self._a1, self.a
        self.drho, self._drho1 = self._drho1, self.drho
        self.dS, self._dS1 = self._dS1, self.dS
        if not (np.all(np.isfinite(self.x)) and np.all(np.isfinite(self.S))):
            raise FloatingPointError(f"elastic solid: non-finite state at t = {self.t:.3e} s "
                                     f"with dt = {dt:.3e} s")
        self.t += dt
        return dt

    def advance_to(self, t_end) -> None:
        """Step until t == t_end (the last step shortened)."""
        while self.t < t_end:
            self.step(min(self.dt_limit(), t_end - self.t))
