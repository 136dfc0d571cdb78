"""Thermo-elastic solid SPH (Gray, Monaghan & Swift 2001): the kernels of the solid inside the melt run.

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
  ``p = c^2 (rho - rho_ref(T))``, ``rho_ref = rho_free / (1 + alpha_lin (T - T_free))^dim``,
  ``c^2 = K / rho_s`` with ``(rho_free, T_free)`` the particle's stress-free state — so a
  free body at uniform T relaxes to p = 0 at exactly ``L = L0 (1 + alpha_lin (T - T_free))``
  in every direction, and a constrained one feels the isotropic thermal stress
  ``-dim K alpha_lin (T - T_free)`` to first order (= -3 K alpha dT in 3D
  [Timoshenko, eq. for thermal stress]);
* momentum [GMS01, eq. (3.1)] with ``sigma = -p I + S``, artificial viscosity Pi_ij
  [Monaghan92, eq. (4.1)] and the artificial stress against the tensile instability
  [GMS01, eqs. (4.1)-(4.4); Monaghan00]:
  ``dv_i/dt = sum_j m_j (sigma_i/rho_i^2 + sigma_j/rho_j^2 - Pi_ij I
  + f_ij^n (R_i + R_j)) . grad_i W_ij``,
  ``f_ij = W(r_ij)/W(dp_ij)`` (dp_ij the pair's spacing in the stress-free state: the
  initial spacing dx of the lattice, and for a particle that solidified closer than dx to
  the solid, the spacing it froze at — :func:`activate_reference_spacing`), ``R_i`` =
  ``-eps sigma'_aa/rho_i^2`` for each tensile principal stress ``sigma'_aa > 0`` (0
  otherwise), rotated back from the principal frame; ``eps = 0.3``, ``n = 4`` [GMS01, sect. 4].

Moduli from E and nu: 3D ``K = E/(3(1 - 2 nu))``; 2D is **plane stress** (a thin plate,
the usual model of a 2D section that is free to expand out of plane):
``K = E/(2(1 - nu))``, so the in-plane Young's modulus is E and free thermal expansion is
alpha dT; ``mu = E/(2(1 + nu))`` in both.  Longitudinal waves in a thin bar travel at
``sqrt(E/rho)``, which the tests check; the fastest (P) wave at
``c_p = sqrt((K + 2 mu (1 - 1/dim))/rho)`` (``K + 4/3 mu`` in 3D) sets the time step.

Two users of the kernels:

* ``sph_server.solver.simulation.Simulation`` with ``[physics] solid = "elastic"`` —
  :func:`solid_rates` gives the rates of its solid particles (kind 0, phase solid) inside
  the melt run: the solid is the melt's wall and moves.  Neighbours of a solid particle
  ``i`` are of three sorts:

  - another solid ``j``: the pair terms above;
  - a liquid ``j``: the melt sees solid particles as moving Adami walls
    (``sph_server.fluid.boundary``: extrapolated pressure p~_i, density rho~_i, viscous velocity
    v~_i), and the solid takes the exact reaction of that wall force, so that fluid-solid
    momentum is conserved pair by pair (the fluid-structure coupling of [Zhang21, sect.
    2.3]: ``dv_i/dt += -sum_j m_j (p_j/rho_j^2 + p~_i/rho~_i^2 + Pi_ij) grad_i W_ij
    + sum_j m_j (mu_j + rho~_i nu) F r^2/(rho_j rho~_i (r^2 + eta^2)) (v~_i - v_j)``,
    with the melt's c0, alpha and nu — the same numbers ``sph_server.fluid.wcsph`` uses for the
    wall's force on the liquid).  Approximation: p~_i is Adami's eq. (27) for a wall at
    rest (``a_w = 0``), the solid's own acceleration is left out of the extrapolation;
  - a fixed particle ``j`` (a wall, kind 2), by ``[physics] solid_support``:
    ``"clamp"`` (default): a mirror of ``i`` held at ``v_j`` — it
    carries ``sigma_i``, ``rho_i``, ``R_i`` (zero normal gradient of stress, as Adami's
    extrapolation is for pressure) and mass ``rho_i V_j``; its velocity enters L, so a
    solid pressed into a wall is compressed and pushed back, and a solid on a wall is
    bonded to it (its face cannot slide);
    ``"contact"``: the wall takes no part in L or the stress sum (the solid's face on it is
    a free surface for the corrected gradient) and pushes back only where a solid particle
    comes closer than dx to it, by the frictionless penalty contact of SPHinXsys
    (:func:`contact_acceleration`): a plate on a table that may slide along it and lift off.

  A liquid ``j`` takes no part in L (the solid deforms with its own particles; the
  correction M^-1 accounts for the missing ones).  A particle that melts leaves the solid
  with S = 0 and continues as fluid (Tait pressure, ``sph_server.fluid.wcsph``); one that
  solidifies starts stress free at its current density, temperature and spacing
  (:func:`update_solid_state`, :func:`activate_reference_spacing`), moving with the solid it
  joins (:func:`join_solid_velocity`).
  With ``[solver] solid_substeps`` > 1 the simulation splits these rates (argument
  ``pairs`` of :func:`solid_rates`): the melt's reaction and gravity (slow, once per melt
  step) and the solid and clamp pairs (fast, every substep of its own stable step:
  :func:`solid_substep_predict`, :func:`solid_substep_correct`, :func:`solid_kick`; in 3D the
  fast rates come from :func:`solid_internal_rates_3d`, the same arithmetic with the pair
  sums in scalars).  With ``[solver] solid_formulation = "total_lagrangian"`` the substeps'
  fast rates come instead from ``sph_server.solid.total_lagrangian`` (deformation gradient of
  a reference configuration, St Venant-Kirchhoff stress with the thermal strain, hourglass
  control); the slow rates (the melt's reaction, gravity) stay :func:`solid_rates`'.
* ``sph_server.solid.standalone.ElasticSolid``, a standalone integrator (velocity Verlet
  with a predicted rate evaluation, as ``sph_server.solver.integrator``) for a solid alone
  with clamped particles, kept as the reference that the in-simulation solid is compared
  against in the tests.

Inertia (mass) scaling, ``[solver] solid_mass_scaling = s`` (default 1, the exact dynamics):
the solid's momentum equation carries the inertial density ``s rho``,
``s dv_i/dt = (the right-hand side above)`` — every acceleration of a solid particle (its own
stress, the melt's reaction, gravity on its true weight ``m g``) is divided by s — and the
solid pairs' Pi_ij uses ``sqrt(s) c_p``, the ``rho c`` of the scaled material
``(s rho)(c_p/sqrt(s))``.  The solid alone then evolves exactly as the unscaled one in time
stretched by sqrt(s) (``x_s(t) = x_1(t/sqrt(s))``): waves travel at ``c_p/sqrt(s)``, periods
and the stable step are sqrt(s) longer, and statics — ``div sigma + rho g = 0`` with the
thermal strain — are unchanged.  It is the conventional (uniform) mass scaling of explicit
dynamics for quasi-static processes [Prior94; Abaqus/Explicit "mass scaling" and "quasi-static
analysis"; Olovsson05 contrast it with selective scaling], valid while the scaled solid's
lowest period is short against the time scale of its load (here the heating) and its
kinetic energy small against its elastic energy (the Abaqus guide: a few per cent):
``sph_server.solid.mass_scaling`` measures both.  The melt-solid pair forces stay equal and opposite,
so what is conserved is the inertial momentum ``sum_melt m v + sum_solid s m v``.

The per-particle 2x2/3x3 algebra (tensile principal part, inverse of the correction matrix)
is in closed form in ``sph_server.solid.closed_form_3x3``.

References
----------
[GMS01] J.P. Gray, J.J. Monaghan, R.P. Swift, Comput. Methods Appl. Mech. Engrg. 190
    (2001) 6641.
[Monaghan00] J.J. Monaghan, J. Comput. Phys. 159 (2000) 290.
[Monaghan92] J.J. Monaghan, Annu. Rev. Astron. Astrophys. 30 (1992) 543.
[BonetLok99] J. Bonet, T.-S.L. Lok, Comput. Methods Appl. Mech. Engrg. 180 (1999) 97.
[Zhang21] C. Zhang, M. Rezavand, X. Hu, J. Comput. Phys. 429 (2021) 110028 (SPHinXsys
    fluid-structure interaction: the solid is a moving wall for the fluid and takes the
    reaction of the fluid's pressure and viscous forces).
[SPHinXsys21] C. Zhang, M. Rezavand, Y. Zhu, Y. Yu, D. Wu, W. Zhang, J. Wang, X. Hu,
    SPHinXsys: an open-source multi-physics and multi-resolution library based on smoothed
    particle hydrodynamics, Comput. Phys. Commun. 267 (2021) 108066 (the library whose
    solid-wall contact :func:`contact_acceleration` follows).
[VollerPrakash87] V.R. Voller, C. Prakash, A fixed grid numerical modelling methodology for
    convection-diffusion mushy region phase-change problems, Int. J. Heat Mass Transfer 30
    (1987) 1709.
[Prior94] A.M. Prior, Applications of implicit and explicit finite element techniques to
    metal forming, J. Mater. Process. Technol. 45 (1994) 649 (mass scaling of quasi-static
    forming in explicit dynamics, checked by the kinetic/internal energy ratio).
[Olovsson05] L. Olovsson, K. Simonsson, M. Unosson, Selective mass scaling for explicit
    finite element analyses, Int. J. Numer. Meth. Engng 63 (2005) 1436.
[Lindgren07] L.-E. Lindgren, Computational Welding Mechanics: Thermomechanical and
    Microstructural Simulations, Woodhead (2007) (filler material in welding and deposition
    models: elements are activated stress free in the current, deformed configuration —
    the "quiet" and "inactive" element methods).
[Michaleris14] P. Michaleris, Modeling metal deposition in heat transfer analyses of additive
    manufacturing processes, Finite Elem. Anal. Des. 86 (2014) 51 (the quiet and inactive
    element methods of material activation compared).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from sph_server.base.kernels import distance2, kernel_dw_over_r, kernel_w, support_radius2
from sph_server.solid.closed_form_3x3 import invert, tensile_part


#: ``pairs`` of :func:`solid_rates`: every neighbour / the melt only / the solid and walls only
PAIRS_ALL = 0
PAIRS_COUPLING = 1
PAIRS_INTERNAL = 2

#: ``support`` of :func:`solid_rates` (``[physics] solid_support``): the wall clamps the solid /
#: the wall is a frictionless contact
SUPPORT_CLAMP = 0
SUPPORT_CONTACT = 1
SUPPORT_CODES = {"clamp": SUPPORT_CLAMP, "contact": SUPPORT_CONTACT}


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
def elastic_stress(rho, S, T, active, rho_free, T_free, c2, alpha_lin, eps_as,
                   out_p, out_sig, out_R):
    """Pressure, total stress and artificial stress of every active particle.

    rho : (n,) float64 kg/m^3;  S : (n, dim, dim) float64 Pa;  T : (n,) float64 K.
    active : (n,) int8 — rows to compute (the others are left untouched).
    rho_free : (n,) float64 kg/m^3, T_free : (n,) float64 K — stress-free state:
    ``rho_ref(T) = rho_free / (1 + alpha_lin (T - T_free))^dim``.
    c2 : m^2/s^2 (K/rho_s);  alpha_lin : 1/K;  eps_as : -.
    out_p : (n,) Pa;  out_sig : (n, dim, dim) Pa (-p I + S);
    out_R : (n, dim, dim) Pa m^6/kg^2 — artificial stress R_i (GMS01 eqs. 4.1-4.3).
    """
    n = rho.shape[0]
    dim = S.shape[1]
    for i in prange(n):
        if not active[i]:
            continue
        rho_ref = rho_free[i] / (1.0 + alpha_lin * (T[i] - T_free[i])) ** dim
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
        inv_r2 = 1.0 / (rho[i] * rho[i])
        ten = np.empty((dim, dim))
        tensile_part(sig, ten)
        for a in range(dim):
            for b in range(dim):
                out_R[i, a, b] = -eps_as * ten[a, b] * inv_r2


@njit(cache=True)
def update_solid_state(kind, phase, rho, T, out_solid, rho_free, T_free, S, w_ref, w_dp):
    """Solid mask and stress-free state after the phases changed; returns the solid count.

    kind, phase : (n,) int8 — a solid is kind 0 with phase 0 (walls, kind 2, are not).
    rho : (n,) float64 kg/m^3;  T : (n,) float64 K.
    out_solid : (n,) int8 — written: 1 for solid particles.
    rho_free, T_free : (n,) float64 — a solid row with ``rho_free == 0`` has just become
        solid (start or solidification): it is set stress free at its current rho and T.
        A non-solid row gets ``rho_free = 0`` (the marker) and ``S = 0``: a particle that
        melts leaves the solid without stress.
    S : (n, dim, dim) float64 Pa — deviatoric stress, zeroed on non-solid rows.
    w_ref : (n,) float64 1/m^dim — the artificial stress's ``W(dp_i)`` (module docstring):
        set to ``w_dp`` on non-solid rows and on rows that have just become solid (the
        lattice's spacing; :func:`activate_reference_spacing` then sets it for a particle
        that froze closer than dx to the solid).
    w_dp : W(dx), 1/m^dim.
    """
    count = 0
    dim = S.shape[1]
    for i in range(kind.shape[0]):
        if kind[i] == 0 and phase[i] == 0:
            out_solid[i] = 1
            count += 1
            if rho_free[i] == 0.0:
                rho_free[i] = rho[i]
                T_free[i] = T[i]
                w_ref[i] = w_dp
        else:
            out_solid[i] = 0
            rho_free[i] = 0.0
            w_ref[i] = w_dp
            for a in range(dim):
                for b in range(dim):
                    S[i, a, b] = 0.0
    return count


@njit(cache=True)
def join_solid_velocity(joined, solid, v, x, nbr_start, nbr_idx, h, w_norm, kernel):
    """Give every particle that has just solidified the velocity of the solid it joins.

    ``v_i = sum_j W_ij v_j / sum_j W_ij`` over its solid neighbours j that were solid before
    (``solid[j] == 1`` and ``joined[j] == 0``); a particle without such neighbours (a drop
    that froze on its own) keeps its velocity.  At the solidification front the melt moves
    with the solid (no slip), as the enthalpy-porosity method enforces by damping the melt's
    velocity to the solid's as its liquid fraction goes to 0 [VollerPrakash87]; a rigid solid
    holds its solidified particles at rest in the same way.  Without it a melt particle that
    freezes while sliding along the solid (the melt's walls are free-slip) enters the elastic
    solid with a velocity jump of m/s against its neighbours, and its strain rate builds tens
    of GPa of stress within a microsecond (the tiny weld, ``docs/results.md``).  The momentum
    ``m (v_before - v_after)`` of the joined particle leaves the books, as it does when a
    rigid solid freezes melt.

    joined : (n,) int8 — rows that just became solid;  solid : (n,) int8;
    v : (n, dim) float64 m/s (joined rows written);  x : (n, dim) m;
    nbr_start (n+1,) int64, nbr_idx (nnz,) int32;  h m;  w_norm;  kernel int.
    Returns the number of joined rows whose velocity was set.
    """
    n, dim = v.shape
    r2max = support_radius2(h)
    count = 0
    vj_sum = np.empty(dim)
    for i in range(n):
        if not joined[i]:
            continue
        wsum = 0.0
        for d in range(dim):
            vj_sum[d] = 0.0
        for kk in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[kk]
            if j == i or not solid[j] or joined[j]:
                continue
            r2 = distance2(x, i, x, j)
            if r2 >= r2max:
                continue
            w = kernel_w(math.sqrt(r2), h, w_norm, kernel)
            wsum += w
            for d in range(dim):
                vj_sum[d] += w * v[j, d]
        if wsum > 0.0:
            for d in range(dim):
                v[i, d] = vj_sum[d] / wsum
            count += 1
    return count


@njit(cache=True)
def activate_reference_spacing(joined, solid, n_transitions, x, nbr_start, nbr_idx, h, w_norm,
                               kernel, w_dp, w_ref):
    """Quiet activation of a solidified particle: its stress-free spacing is the one it froze at.

    A particle that solidifies is activated stress free in its current configuration, as
    filler material is in welding and deposition models [Lindgren07; Michaleris14]: S = 0 and
    p = 0 at its current density and temperature (:func:`update_solid_state`) and, here, the
    artificial stress's reference spacing of its pairs set to the spacing it froze at:
    ``w_ref_i = max(W(dx), max_j W(r_ij))`` over its solid neighbours j, so that in
    ``f_ij = W(r_ij) / max(w_ref_i, w_ref_j)`` (:func:`solid_rates`) the pair starts at
    ``f_ij <= 1`` as every pair of the stress-free lattice does [GMS01, sect. 4: ``f = W(r)/W(dp)``
    with dp the spacing of the unstressed particles].  Without it a melt particle that froze
    at r < dx beside the solid starts its pairs at ``f_ij^4 = (W(r)/W(dx))^4`` (7 at 0.7 dx,
    Wendland C2, h = 1.3 dx): once it is in tension (its thermal contraction as it cools),
    the pair's artificial repulsion ``eps f_ij^4 sigma/rho^2`` exceeds the attraction
    ``sigma/rho^2`` of the tension itself where ``eps f^4 > 1`` (r < 0.82 dx at eps = 0.3),
    so the pair pushes itself apart, which stretches the particle further: its tension grows
    without bound (a 2D block: -2.6 GPa for 50 K of cooling whose constrained thermal stress
    is 0.18 GPa; the tiny weld's frozen melt: tens of GPa, ``docs/results.md``).

    Rows of the stress-free lattice (``n_transitions == 0``: never melted) keep
    ``w_ref = W(dx)``, so a solid that never melts runs as before, bit for bit.

    joined : (n,) int8 — rows that just became solid;  solid : (n,) int8;
    n_transitions : (n,) int16 — phase changes so far (0: the initial lattice);
    x : (n, dim) float64 m;  nbr_start (n+1,) int64, nbr_idx (nnz,) int32;  h m;  w_norm;
    kernel int;  w_dp : W(dx), 1/m^dim;  w_ref : (n,) float64 1/m^dim, joined rows written.
    Returns the number of rows whose reference spacing came out below dx.
    """
    n = x.shape[0]
    r2max = support_radius2(h)
    count = 0
    for i in range(n):
        if not joined[i] or not solid[i] or n_transitions[i] == 0:
            continue
        w_max = w_dp
        for kk in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[kk]
            if j == i or not solid[j]:
                continue
            r2 = distance2(x, i, x, j)
            if r2 >= r2max:
                continue
            w = kernel_w(math.sqrt(r2), h, w_norm, kernel)
            if w > w_max:
                w_max = w
        w_ref[i] = w_max
        if w_max > w_dp:
            count += 1
    return count


@njit(cache=True)
def jaumann_rate(i, Lg, Mc, S, shear_mod, out_dS):
    """Corrected velocity gradient → Hooke/Jaumann stress rate of particle i; returns tr L.

    ``L = Lg M^-1`` (kernel-gradient correction [BonetLok99], exact for a linear velocity
    field also at a free surface, where the plain sums miss the absent neighbours; skipped
    when M is near singular), ``e = (L + L^T)/2``, ``Omega = (L - L^T)/2``,
    ``dS/dt = 2 mu (e - tr(e)/dim I) + S Omega^T + Omega S`` [GMS01, eq. (2.6)].
    Lg, Mc : (dim, dim) float64; S, out_dS : (n, dim, dim) Pa, Pa/s.
    """
    dim = Lg.shape[0]
    B = np.empty((dim, dim))
    if invert(Mc, B):
        L = np.zeros((dim, dim))
        for a in range(dim):
            for b in range(dim):
                acc = 0.0
                for c in range(dim):
                    acc += Lg[a, c] * B[c, b]
                L[a, b] = acc
        Lg = L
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
    return tr


@njit(cache=True)
def contact_acceleration(contact_density, contact_grad, c2_contact, rho_i, acc):
    """Add the wall's contact force on solid particle i to ``acc`` (m/s^2, (dim,)).

    The solid–wall contact of SPHinXsys [SPHinXsys21] as its source writes it
    (``ContactDensitySummation`` and ``ContactForceFromWall`` in
    ``src/shared/particle_dynamics/solid_dynamics/contact_dynamics.cpp``): the contact density
    ``sigma_i = sum_w m_w max(W_iw - W(dx), 0)`` counts only walls closer than one spacing dx
    (so a solid that rests exactly one spacing above its wall feels nothing), the contact
    pressure is ``p_i = sigma_i K/rho_s`` and the acceleration
    ``a_i = -2 (p_i / rho_i) sum_w V_w grad_i W_iw`` — normal to a flat wall, frictionless,
    repulsive only (a solid may slide along its support and lift off it).

    contact_density : kg/m^3;  contact_grad : (dim,) 1/m, ``sum_w V_w grad_i W_iw``;
    c2_contact : m^2/s^2 (K/rho_s);  rho_i : kg/m^3.
    """
    coef = -2.0 * contact_density * c2_contact / rho_i
    for d in range(acc.shape[0]):
        acc[d] += coef * contact_grad[d]


@njit(cache=True)
def fn_power(q, n_as):
    """``q ** n_as`` of the artificial stress's ``f_ij^n``, by two squarings for the usual
    n = 4 [GMS01, sect. 4] (pow() costs more than the rest of a pair)."""
    if n_as == 4.0:
        q2 = q * q
        return q2 * q2
    return q ** n_as


@njit(cache=True, parallel=True)
def solid_rates(x, v, m, rho, S, sig, R, solid, mobile, rho_eff, p_wall, v_visc,
                nbr_start, nbr_idx, h, kernel, w_norm, shear_mod, c_solid, alpha_solid,
                n_as, w_dp, w_ref, c0, alpha_fluid, nu, gravity, inv_inertia, pairs, support,
                c2_contact, out_a, out_drho, out_dS):
    """Rates of the elastic solid particles inside the melt run (module docstring).

    ``pairs`` picks the neighbours that contribute (the split of multiple time stepping,
    :func:`solid_substep_predict`):

    * ``PAIRS_ALL`` (0): every neighbour, plus gravity.  Writes rows with ``solid[i] == 1``
      of ``out_a`` and ``out_drho`` (the other rows are left to the fluid's kernel) and
      every row of ``out_dS`` (zero off the solid);
    * ``PAIRS_COUPLING`` (1): only the liquid neighbours (the reaction of the melt's wall
      force), plus gravity — the slow force.  Writes solid rows of ``out_a`` only;
      ``out_drho`` and ``out_dS`` are not touched (may be empty);
    * ``PAIRS_INTERNAL`` (2): only solid and fixed neighbours (stress, artificial stress
      and viscosity, the clamp), no gravity — the fast force.  Writes as ``PAIRS_ALL``.

    ``PAIRS_COUPLING + PAIRS_INTERNAL`` is ``PAIRS_ALL`` up to the order of the sums.

    x, v : (n, dim) float64 m, m/s;  m, rho : (n,) float64 kg, kg/m^3 (own density);
    S, sig, R : (n, dim, dim) float64 — deviatoric, total and artificial stress
        (:func:`elastic_stress`; read on solid rows);
    solid : (n,) int8 — 1 elastic solid;  mobile : (n,) int8 — 1 liquid that moves
        (all zero when the scene has no fluid); every other particle is fixed (a clamp);
    rho_eff, p_wall, v_visc : (n,) kg/m^3, (n,) Pa, (n, dim) m/s — the Adami density,
        pressure and viscous velocity of solid rows (``sph_server.fluid.boundary``) and rho, the
        Tait pressure and v of liquid rows; read only when ``mobile`` has a 1 (may be empty
        otherwise);
    nbr_start (n+1,) int64, nbr_idx (nnz,) int32;  h m;  kernel int;  w_norm kernel norm.;
    shear_mod : Pa;  c_solid : m/s (P-wave speed, for Pi_ij of solid pairs);
    alpha_solid : -;  n_as : artificial-stress exponent;  w_dp : W(dx), 1/m^dim (the
    contact's threshold);  w_ref : (n,) float64 1/m^dim — ``W(dp_i)`` of the artificial
    stress, ``f_ij = W(r_ij)/max(w_ref_i, w_ref_j)`` (:func:`activate_reference_spacing`; W(dx)
    on the lattice);
    c0 : m/s, alpha_fluid : -, nu : m^2/s — the melt's, for the reaction of its wall force;
    gravity : (dim,) float64 m/s^2;  inv_inertia : 1/s of the mass scaling (module docstring;
    every solid acceleration is multiplied by it, 1.0 exactly without scaling);
    pairs : int (above).
    support : int — what a fixed particle is to the solid: ``SUPPORT_CLAMP`` (0, a mirror of
        i held at the wall's velocity) or ``SUPPORT_CONTACT`` (1, frictionless penalty contact,
        :func:`contact_acceleration`);  c2_contact : m^2/s^2, the contact stiffness K/rho_s
        (read with ``SUPPORT_CONTACT`` only).
    out_a : (n, dim) m/s^2;  out_drho : (n,) kg/(m^3 s);  out_dS : (n, dim, dim) Pa/s.
    """
    n, dim = x.shape
    r2max = support_radius2(h)
    eta2 = 0.01 * h * h
    coupling = pairs != PAIRS_INTERNAL
    internal = pairs != PAIRS_COUPLING
    for i in prange(n):
        if internal:
            for a in range(dim):
                for b in range(dim):
                    out_dS[i, a, b] = 0.0
        if not solid[i]:
            continue
        Lg = np.zeros((dim, dim))
        Mc = np.zeros((dim, dim))
        acc = np.zeros(dim)
        contact_density = 0.0  # sum_wall m_j max(W_ij - W(dx), 0), kg/m^3
        contact_grad = np.zeros(dim)  # sum_wall V_j grad_i W_ij, 1/m
        rho_i = rho[i]
        ri2 = 1.0 / (rho_i * rho_i)
        xij = np.empty(dim)
        for kk in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[kk]
            if (mobile[j] and not coupling) or (not mobile[j] and not internal):
                continue  # a pair the split leaves to the other rate
            r2 = 0.0
            for d in range(dim):
                xij[d] = x[i, d] - x[j, d]
                r2 += xij[d] * xij[d]
            if r2 >= r2max:
                continue
            r = math.sqrt(r2)
            F = kernel_dw_over_r(r, h, w_norm, kernel)
            if mobile[j]:
                # reaction of the Adami wall force on the liquid j (sph_server.fluid.wcsph)
                rw = rho_eff[i]
                vdotx = 0.0
                for d in range(dim):
                    vdotx += (v_visc[i, d] - v[j, d]) * xij[d]
                coef = p_wall[i] / (rw * rw) + p_wall[j] / (rho[j] * rho[j])
                if alpha_fluid > 0.0 and vdotx < 0.0:
                    coef += -alpha_fluid * c0 * (h * vdotx / (r2 + eta2)) / (0.5 * (rho[j] + rw))
                lam = 0.0
                if nu > 0.0:
                    lam = m[j] * (rho[j] * nu + rw * nu) * F * r2 / (rho[j] * rw * (r2 + eta2))
                for d in range(dim):
                    acc[d] += -m[j] * coef * F * xij[d] + lam * (v_visc[i, d] - v[j, d])
                continue
            if solid[j]:
                Vj = m[j] / rho[j]
                mj = m[j]
                rho_j = rho[j]
                jj = np.int64(j)
            elif support == SUPPORT_CONTACT:
                # frictionless contact with the fixed particle: no part in L or the stress sum
                w_over = kernel_w(r, h, w_norm, kernel) - w_dp
                if w_over > 0.0:
                    contact_density += m[j] * w_over
                Vj = m[j] / rho[j]
                for d in range(dim):
                    contact_grad[d] += Vj * F * xij[d]
                continue
            else:
                # fixed particle: a mirror of i at the wall's velocity
                Vj = m[j] / rho[j]
                mj = rho_i * Vj
                rho_j = rho_i
                jj = np.int64(i)
            vdotx = 0.0
            for d in range(dim):
                vdotx += (v[i, d] - v[j, d]) * xij[d]
            for a in range(dim):
                for b in range(dim):
                    Lg[a, b] += Vj * (v[j, a] - v[i, a]) * F * xij[b]
                    Mc[a, b] -= Vj * F * xij[a] * xij[b]
            pi_ij = 0.0
            if alpha_solid > 0.0 and vdotx < 0.0:
                mu_ij = h * vdotx / (r2 + eta2)
                pi_ij = -alpha_solid * c_solid * mu_ij / (0.5 * (rho_i + rho_j))
            fn = 0.0
            if n_as > 0.0:
                fn = fn_power(kernel_w(r, h, w_norm, kernel) / max(w_ref[i], w_ref[jj]), n_as)
            rj2 = 1.0 / (rho_j * rho_j)
            for a in range(dim):
                s = 0.0
                for b in range(dim):
                    tab = sig[i, a, b] * ri2 + sig[jj, a, b] * rj2 + fn * (R[i, a, b] + R[jj, a, b])
                    if a == b:
                        tab -= pi_ij
                    s += tab * F * xij[b]
                acc[a] += mj * s
        if contact_density > 0.0:
            contact_acceleration(contact_density, contact_grad, c2_contact, rho_i, acc)
        if not internal:
            for a in range(dim):
                out_a[i, a] = (acc[a] + gravity[a]) * inv_inertia
            continue
        if coupling:
            for a in range(dim):
                out_a[i, a] = (acc[a] + gravity[a]) * inv_inertia
        else:
            for a in range(dim):
                out_a[i, a] = acc[a] * inv_inertia
        out_drho[i] = -rho_i * jaumann_rate(i, Lg, Mc, S, shear_mod, out_dS)


@njit(cache=True, parallel=True)
def solid_substep_predict(x, v, rho, S, a, a_slow, drho, dS, solid, dt, v_start, rho_start, S_start, x_ref,
                          out_disp2):
    """Predict of one solid substep (velocity Verlet as ``sph_server.solver.integrator``), solid rows.

    Saves ``v_start, rho_start, S_start`` (the substep's start), then with ``A = a + a_slow``
    ``x += dt v + dt^2/2 A``, ``v += dt A``, ``rho += dt drho``, ``S += dt dS`` and
    writes ``out_disp2[i] = |x_i - x_ref_i|^2`` (the displacement since the melt step
    began, checked against the neighbour skin).

    x, v, a, x_ref : (n, dim) float64 m, m/s, m/s^2, m;  a_slow : (n, dim) m/s^2, the slow
    force held over the melt step;  rho, drho : (n,) kg/m^3, kg/(m^3 s);
    S, dS : (n, dim, dim) Pa, Pa/s;  solid : (n,) int8;  dt : s;
    v_start, rho_start, S_start, out_disp2 : written on solid rows.
    """
    n, dim = x.shape
    half = 0.5 * dt * dt
    for i in prange(n):
        if not solid[i]:
            continue
        d2 = 0.0
        for d in range(dim):
            v_start[i, d] = v[i, d]
            acc = a[i, d] + a_slow[i, d]
            x[i, d] += dt * v[i, d] + half * acc
            v[i, d] += dt * acc
            dd = x[i, d] - x_ref[i, d]
            d2 += dd * dd
        out_disp2[i] = d2
        rho_start[i] = rho[i]
        rho[i] += dt * drho[i]
        for p in range(dim):
            for q in range(dim):
                S_start[i, p, q] = S[i, p, q]
                S[i, p, q] += dt * dS[i, p, q]


@njit(cache=True, parallel=True)
def solid_substep_correct(v, rho, S, v_start, rho_start, S_start, a0, drho0, dS0, a1, drho1, dS1, a_slow,
                          solid, dt):
    """Correct of one solid substep: ``v = v_start + dt/2 (a0 + a1) + dt a_slow``, rho and S
    by the trapezoid (``rho = rho_start + dt/2 (drho0 + drho1)``)."""
    n, dim = v.shape
    hdt = 0.5 * dt
    for i in prange(n):
        if not solid[i]:
            continue
        for d in range(dim):
            v[i, d] = v_start[i, d] + hdt * (a0[i, d] + a1[i, d]) + dt * a_slow[i, d]
        rho[i] = rho_start[i] + hdt * (drho0[i] + drho1[i])
        for p in range(dim):
            for q in range(dim):
                S[i, p, q] = S_start[i, p, q] + hdt * (dS0[i, p, q] + dS1[i, p, q])


@njit(cache=True, parallel=True)
def solid_kick(v, v_from, a1, a0, solid, dt):
    """``v = v_from + dt (a1 - a0)`` on solid rows (the end-of-step correction of the slow
    force: from the held ``a0`` to the trapezoid of ``a0`` and ``a1``, with dt = half step).

    v, v_from, a1, a0 : (n, dim) float64 m/s, m/s, m/s^2, m/s^2;  solid : (n,) int8;  dt : s.
    """
    n, dim = v.shape
    for i in prange(n):
        if solid[i]:
            for d in range(dim):
                v[i, d] = v_from[i, d] + dt * (a1[i, d] - a0[i, d])


@njit(cache=True, parallel=True)
def solid_internal_rates_3d(x, v, m, rho, S, sig, R, solid, mobile, nbr_start, nbr_idx, h,
                            kernel, w_norm, shear_mod, c_solid, alpha_solid, n_as, w_dp, w_ref,
                            inv_inertia, support, c2_contact, sig_over_rho2, out_a, out_drho,
                            out_dS):
    """:func:`solid_rates` with ``pairs = PAIRS_INTERNAL`` in 3D, the same arithmetic (bit for
    bit) with the pair sums in scalars: the fast rates of the solid's substeps.

    Every floating-point operation of :func:`solid_rates` is kept, in the same order; what
    changes is where the values live: the sums ``L_g``, ``M`` and the acceleration are 21
    scalars instead of small heap arrays (which the compiler keeps in memory, a load and a
    store per term), the three components are written out, and ``sigma_j / rho_j^2`` — the
    same product ``sig_j * (1 / (rho_j rho_j))`` that :func:`solid_rates` forms per pair — is
    formed once per particle (first loop, into ``sig_over_rho2``; a clamp pair's mirror
    carries ``sigma_i / rho_i^2``, the same row).  The tests compare the two kernels bit for
    bit (``tests/physics/test_elastic_fast_rates.py``).

    Arguments as :func:`solid_rates` (x, v : (n, 3); S, sig, R : (n, 3, 3)), without the melt's
    and gravity's (this split has neither); sig_over_rho2 : (n, 3, 3) float64 Pa m^6/kg^2,
    scratch, written on solid rows.  Writes solid rows of ``out_a`` and ``out_drho`` and every
    row of ``out_dS`` (zero off the solid), as :func:`solid_rates`.
    """
    n = x.shape[0]
    r2max = support_radius2(h)
    eta2 = 0.01 * h * h
    for i in prange(n):
        if solid[i]:
            inv2 = 1.0 / (rho[i] * rho[i])
            for a in range(3):
                for b in range(3):
                    sig_over_rho2[i, a, b] = sig[i, a, b] * inv2
    for i in prange(n):
        for a in range(3):
            for b in range(3):
                out_dS[i, a, b] = 0.0
        if not solid[i]:
            continue
        l00 = l01 = l02 = l10 = l11 = l12 = l20 = l21 = l22 = 0.0
        m00 = m01 = m02 = m10 = m11 = m12 = m20 = m21 = m22 = 0.0
        ac0 = ac1 = ac2 = 0.0
        contact_density = 0.0
        cg0 = cg1 = cg2 = 0.0
        rho_i = rho[i]
        xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
        vi0, vi1, vi2 = v[i, 0], v[i, 1], v[i, 2]
        q00, q01, q02 = sig_over_rho2[i, 0, 0], sig_over_rho2[i, 0, 1], sig_over_rho2[i, 0, 2]
        q10, q11, q12 = sig_over_rho2[i, 1, 0], sig_over_rho2[i, 1, 1], sig_over_rho2[i, 1, 2]
        q20, q21, q22 = sig_over_rho2[i, 2, 0], sig_over_rho2[i, 2, 1], sig_over_rho2[i, 2, 2]
        R00, R01, R02 = R[i, 0, 0], R[i, 0, 1], R[i, 0, 2]
        R10, R11, R12 = R[i, 1, 0], R[i, 1, 1], R[i, 1, 2]
        R20, R21, R22 = R[i, 2, 0], R[i, 2, 1], R[i, 2, 2]
        w_ref_i = w_ref[i]
        for kk in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[kk]
            if mobile[j]:
                continue  # the melt's pairs are the slow rate's
            x0 = xi0 - x[j, 0]
            x1 = xi1 - x[j, 1]
            x2 = xi2 - x[j, 2]
            r2 = x0 * x0
            r2 += x1 * x1
            r2 += x2 * x2
            if r2 >= r2max:
                continue
            r = math.sqrt(r2)
            F = kernel_dw_over_r(r, h, w_norm, kernel)
            if solid[j]:
                Vj = m[j] / rho[j]
                mj = m[j]
                rho_j = rho[j]
                jj = np.int64(j)
            elif support == SUPPORT_CONTACT:
                w_over = kernel_w(r, h, w_norm, kernel) - w_dp
                if w_over > 0.0:
                    contact_density += m[j] * w_over
                Vj = m[j] / rho[j]
                cg0 += Vj * F * x0
                cg1 += Vj * F * x1
                cg2 += Vj * F * x2
                continue
            else:
                Vj = m[j] / rho[j]
                mj = rho_i * Vj
                rho_j = rho_i
                jj = np.int64(i)
            vj0, vj1, vj2 = v[j, 0], v[j, 1], v[j, 2]
            vdotx = 0.0
            vdotx += (vi0 - vj0) * x0
            vdotx += (vi1 - vj1) * x1
            vdotx += (vi2 - vj2) * x2
            d0 = Vj * (vj0 - vi0) * F
            d1 = Vj * (vj1 - vi1) * F
            d2 = Vj * (vj2 - vi2) * F
            l00 += d0 * x0
            l01 += d0 * x1
            l02 += d0 * x2
            l10 += d1 * x0
            l11 += d1 * x1
            l12 += d1 * x2
            l20 += d2 * x0
            l21 += d2 * x1
            l22 += d2 * x2
            g = Vj * F
            g0 = g * x0
            g1 = g * x1
            g2 = g * x2
            m00 -= g0 * x0
            m01 -= g0 * x1
            m02 -= g0 * x2
            m10 -= g1 * x0
            m11 -= g1 * x1
            m12 -= g1 * x2
            m20 -= g2 * x0
            m21 -= g2 * x1
            m22 -= g2 * x2
            pi_ij = 0.0
            if alpha_solid > 0.0 and vdotx < 0.0:
                mu_ij = h * vdotx / (r2 + eta2)
                pi_ij = -alpha_solid * c_solid * mu_ij / (0.5 * (rho_i + rho_j))
            fn = 0.0
            if n_as > 0.0:
                fn = fn_power(kernel_w(r, h, w_norm, kernel) / max(w_ref_i, w_ref[jj]), n_as)
            t00 = q00 + sig_over_rho2[jj, 0, 0] + fn * (R00 + R[jj, 0, 0]) - pi_ij
            t01 = q01 + sig_over_rho2[jj, 0, 1] + fn * (R01 + R[jj, 0, 1])
            t02 = q02 + sig_over_rho2[jj, 0, 2] + fn * (R02 + R[jj, 0, 2])
            t10 = q10 + sig_over_rho2[jj, 1, 0] + fn * (R10 + R[jj, 1, 0])
            t11 = q11 + sig_over_rho2[jj, 1, 1] + fn * (R11 + R[jj, 1, 1]) - pi_ij
            t12 = q12 + sig_over_rho2[jj, 1, 2] + fn * (R12 + R[jj, 1, 2])
            t20 = q20 + sig_over_rho2[jj, 2, 0] + fn * (R20 + R[jj, 2, 0])
            t21 = q21 + sig_over_rho2[jj, 2, 1] + fn * (R21 + R[jj, 2, 1])
            t22 = q22 + sig_over_rho2[jj, 2, 2] + fn * (R22 + R[jj, 2, 2]) - pi_ij
            s0 = 0.0
            s0 += t00 * F * x0
            s0 += t01 * F * x1
            s0 += t02 * F * x2
            s1 = 0.0
            s1 += t10 * F * x0
            s1 += t11 * F * x1
            s1 += t12 * F * x2
            s2 = 0.0
            s2 += t20 * F * x0
            s2 += t21 * F * x1
            s2 += t22 * F * x2
            ac0 += mj * s0
            ac1 += mj * s1
            ac2 += mj * s2
        if contact_density > 0.0:
            coef = -2.0 * contact_density * c2_contact / rho_i
            ac0 += coef * cg0
            ac1 += coef * cg1
            ac2 += coef * cg2
        out_a[i, 0] = ac0 * inv_inertia
        out_a[i, 1] = ac1 * inv_inertia
        out_a[i, 2] = ac2 * inv_inertia
        Lg = np.empty((3, 3))
        Mc = np.empty((3, 3))
        Lg[0, 0], Lg[0, 1], Lg[0, 2] = l00, l01, l02
        Lg[1, 0], Lg[1, 1], Lg[1, 2] = l10, l11, l12
        Lg[2, 0], Lg[2, 1], Lg[2, 2] = l20, l21, l22
        Mc[0, 0], Mc[0, 1], Mc[0, 2] = m00, m01, m02
        Mc[1, 0], Mc[1, 1], Mc[1, 2] = m10, m11, m12
        Mc[2, 0], Mc[2, 1], Mc[2, 2] = m20, m21, m22
        out_drho[i] = -rho_i * jaumann_rate(i, Lg, Mc, S, shear_mod, out_dS)
