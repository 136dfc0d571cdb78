"""Total-Lagrangian substep of the elastic solid (``[solver] solid_formulation``).

The solid's fast rates (its own stress, the clamp or contact of the walls: what the substeps
of ``Simulation._multirate_step`` integrate) from the deformation gradient of a reference
configuration instead of the rate form of ``sph_server.solid.elastic_solid`` (velocity
gradient, Jaumann rate, continuity, artificial stress).  With the reference positions
``X``, reference volumes ``V0_j = m_j / rho_j`` (both at the reference's time), the
kernel-gradient correction of the reference [BonetLok99]
``B_i = sum_j V0_j X_ji (x) grad0_i W_ij`` and the corrected gradients
``g_ij = V0_j B_i^-1 grad0_i W_ij`` (``grad0_i W_ij = (1/R) dW/dR X_ij``, R = |X_ij|),
computed once per reference (:func:`tl_reference`):

* deformation gradient [VRC06, eq. (16)]: ``F_i = [sum_j x_ji (x) g_ij] F_prev_i`` (exact,
  ``F = A``, for every affine motion ``x = A X + b``, at a free surface too);
* thermo-elastic second Piola-Kirchhoff stress (St Venant-Kirchhoff with an isotropic
  thermal strain, K and mu as ``elastic_moduli``, plane stress in 2D):
  ``E = (F^T F - I)/2``, ``e_th = ((1 + alpha_lin (T - T_free))^2 - 1)/2``,
  ``S = K (tr E - dim e_th) I + 2 mu (E - tr E / dim I)`` — a free body at uniform T is
  stress free at exactly ``F = (1 + alpha_lin (T - T_free)) I``, the state the rate form
  relaxes to (``elastic_solid``: ``rho_ref(T)``);
* viscous damping in place of Monaghan's Pi of the solid pairs: a Kelvin-Voigt stress
  ``sigma_v = 2 eta sym(L)``, ``L = dF/dt F^-1``, with ``eta = alpha_solid rho c h /
  (2 (dim + 2))`` — the shear viscosity ``nu = alpha c h / 8`` (2D), ``alpha c h / 10`` (3D)
  that Pi represents [Monaghan05, sect. 4.4] (c the P-wave speed, ``sqrt(s) c_p`` with mass
  scaling, as Pi uses);
* first Piola-Kirchhoff stress ``P = F S + J sigma_v F^-T`` and momentum [VRC06, eq. (20)]:
  ``m_i dv_i/dt = sum_j (Q_i g_ij - Q_j g_ji)``, ``Q_i = V0_i P_i F_prev_i^T / J_prev_i``
  (the stress of the reference configuration) — the force is minus the gradient of the
  discrete elastic energy ``sum_i V0_i W(F_i)``; per pair no square root, no kernel
  evaluation, no division; the pair terms are antisymmetric bit for bit (``g_ij`` and
  ``g_ji`` stored once per pair in both rows), so the solid's momentum is conserved to
  round-off;
* hourglass control [Ganzenmueller15, eq. (20)] (its zero-energy modes: particle motions
  that leave every F unchanged):
  ``f_i += gamma E V0_i V0_j W0_ij / R^4 [((Fr_i + Fr_j)/2 X_ij - x_ij) . x_ij] x_ij``
  (``Fr = F F_prev^-1`` the deformation since the reference, whose X_ij it compares with)
  — Ganzenmueller's ``1/2 gamma E V0_i V0_j W0 / R^2 (delta^i + delta^j) x_ij / r`` with
  ``delta^i = (F_i X_ij - x_ij) . x_ij / r`` and the current distance r replaced by R
  (small strain: no square root or division per pair); gamma = ``[solver] solid_hourglass``
  (default 0.1, TrixiParticles' ``PenaltyForceGanzenmueller``); zero for every affine motion;
* walls (kind 2): ``"clamp"`` — they are reference neighbours (their fixed positions enter
  F, the face on them is bonded) and a mirror of i: ``Q_j g_ji -> -Q_i g_ij``, F_j = F_i in
  the hourglass term; ``"contact"`` — not in F, the penalty contact of
  ``elastic_solid.contact_acceleration`` over the walls of the neighbour list.

Outputs beside the rates, for the melt's walls, the output and the checks: the Cauchy stress
of the elastic part ``sigma = F S F^T / J`` as pressure ``p = -tr(sigma)/dim`` and deviator
``S_dev = sigma + p I`` and the density ``rho = rho_free / J`` (``rho_free`` the density of the
stress-free state at T_free, as in the rate form).

The reference (:func:`tl_reference`) is the configuration at the last reference update:
every neighbour build (the rows are reordered then) and every change of the solid set
(melting, solidification).  At an update the deformation so far is kept in
``F_prev = F`` (the reference's F), so the stress is continuous: an updated reference,
total-Lagrangian between updates.  A particle that melts leaves the reference (its
neighbours lose the pair and their correction B is recomputed without it); one that
solidifies enters with ``F_prev = I`` at its current position, density and temperature —
stress free in the configuration it froze in, as ``update_solid_state`` and
``activate_reference_spacing`` make it in the rate form.

References
----------
[VRC06] R. Vignjevic, J.R. Reveles, J. Campbell, SPH in a total Lagrangian formalism, CMES 14
    (2006) 181.
[Ganzenmueller15] G.C. Ganzenmueller, An hourglass control algorithm for Lagrangian Smooth
    Particle Hydrodynamics, Comput. Methods Appl. Mech. Engrg. 286 (2015) 87.
[BonetLok99] J. Bonet, T.-S.L. Lok, Comput. Methods Appl. Mech. Engrg. 180 (1999) 97.
[Monaghan05] J.J. Monaghan, Smoothed particle hydrodynamics, Rep. Prog. Phys. 68 (2005) 1703.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from sph_server.base.kernels import kernel_dw_over_r, kernel_w, support_radius2
from sph_server.solid.closed_form_3x3 import invert

#: ``[solver] solid_formulation``: the rate form of ``elastic_solid`` (default) / this module
FORMULATIONS = ("updated", "total_lagrangian")


@njit(cache=True)
def tl_reference(solid, wall, x, m, rho, nbr_start, nbr_idx, h, w_norm, kernel, clamp,
                 young, hourglass):
    """Reference pairs of the solid rows from the current configuration (module docstring).

    solid : (n,) int8 — solid rows;  wall : (n,) int8 — fixed rows (walls, kind 2);
    x : (n, dim) float64 m — the reference positions X (the current ones);
    m, rho : (n,) float64 kg, kg/m^3 — V0 = m / rho;
    nbr_start (n+1,) int64, nbr_idx (nnz,) int32 — the neighbour list (radius 2h + skin);
    h m;  w_norm;  kernel int;  clamp : bool — walls are reference neighbours (``"clamp"``)
    rather than contacts;  young : Pa (E);  hourglass : gamma.

    Returns ``(ref_start (n+1,) int64, ref_idx (k,) int32, ref_X (k, dim) m — X_ij,
    g_own (k, dim) — g_ij, g_mir (k, dim) — g_ji (-g_ij for a wall: its mirror),
    hg (k,) kg/(m^2 s^2) — gamma E V0_i V0_j W0_ij / R^4, wall_start (n+1,) int64,
    wall_idx (kw,) int32 — the contact walls of each row, isolated (n,) int8 — solid rows
    whose B is singular (too few neighbours): no pairs, F = I)``.  The pairs are
    symmetric: j in i's rows iff i in j's (solid j), with the same values.
    """
    n, dim = x.shape
    r2max = support_radius2(h)
    Binv = np.zeros((n, dim, dim))
    isolated = np.zeros(n, dtype=np.int8)
    Bi = np.empty((dim, dim))
    out = np.empty((dim, dim))
    # B of every solid row over its non-isolated neighbours, again until no row becomes
    # isolated: B_i must sum exactly the pairs that i's rows hold, or F_i != I at the reference
    changed = True
    while changed:
        changed = False
        for i in range(n):
            if not solid[i] or isolated[i]:
                continue
            for a in range(dim):
                for b in range(dim):
                    Bi[a, b] = 0.0
            for kk in range(nbr_start[i], nbr_start[i + 1]):
                j = nbr_idx[kk]
                if j == i or not ((solid[j] and not isolated[j]) or (clamp and wall[j])):
                    continue
                r2 = 0.0
                for d in range(dim):
                    r2 += (x[i, d] - x[j, d]) ** 2
                if r2 >= r2max:
                    continue
                Fk = kernel_dw_over_r(math.sqrt(r2), h, w_norm, kernel)
                Vj = m[j] / rho[j]
                for a in range(dim):
                    for b in range(dim):
                        Bi[a, b] -= Vj * Fk * (x[i, a] - x[j, a]) * (x[i, b] - x[j, b])
            if invert(Bi, out):
                for a in range(dim):
                    for b in range(dim):
                        Binv[i, a, b] = out[a, b]
            else:
                isolated[i] = 1
                changed = True
    # count
    ref_start = np.zeros(n + 1, dtype=np.int64)
    wall_start = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        c = 0
        cw = 0
        if solid[i] and not isolated[i]:
            for kk in range(nbr_start[i], nbr_start[i + 1]):
                j = nbr_idx[kk]
                if j == i:
                    continue
                if wall[j] and not clamp:
                    cw += 1
                    continue
                if not ((solid[j] and not isolated[j]) or (clamp and wall[j])):
                    continue
                r2 = 0.0
                for d in range(dim):
                    r2 += (x[i, d] - x[j, d]) ** 2
                if r2 < r2max:
                    c += 1
        ref_start[i + 1] = ref_start[i] + c
        wall_start[i + 1] = wall_start[i] + cw
    k = ref_start[n]
    ref_idx = np.empty(k, dtype=np.int32)
    ref_X = np.empty((k, dim))
    g_own = np.empty((k, dim))
    g_mir = np.empty((k, dim))
    hg = np.empty(k)
    wall_idx = np.empty(wall_start[n], dtype=np.int32)
    Xv = np.empty(dim)
    Xn = np.empty(dim)
    for i in range(n):
        if not solid[i] or isolated[i]:
            continue
        c = ref_start[i]
        cw = wall_start[i]
        Vi = m[i] / rho[i]
        for kk in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[kk]
            if j == i:
                continue
            if wall[j] and not clamp:
                wall_idx[cw] = j
                cw += 1
                continue
            if not ((solid[j] and not isolated[j]) or (clamp and wall[j])):
                continue
            r2 = 0.0
            for d in range(dim):
                Xv[d] = x[i, d] - x[j, d]
                Xn[d] = x[j, d] - x[i, d]
                r2 += Xv[d] * Xv[d]
            if r2 >= r2max:
                continue
            R = math.sqrt(r2)
            Fk = kernel_dw_over_r(R, h, w_norm, kernel)
            Vj = m[j] / rho[j]
            ref_idx[c] = j
            for d in range(dim):
                ref_X[c, d] = Xv[d]
            _corrected_gradient(Binv, i, Fk, Xv, Vj, g_own, c)
            if solid[j]:
                _corrected_gradient(Binv, j, Fk, Xn, Vi, g_mir, c)
            else:
                for d in range(dim):  # the wall's mirror of i
                    g_mir[c, d] = -g_own[c, d]
            hg[c] = hourglass * young * kernel_w(R, h, w_norm, kernel) * (Vi * Vj) / (r2 * r2)
            c += 1
    return ref_start, ref_idx, ref_X, g_own, g_mir, hg, wall_start, wall_idx, isolated


@njit(cache=True)
def _corrected_gradient(Binv, i, Fk, Xv, V, out, c):
    """``out[c] = V B_i^-1 (Fk Xv)``: the corrected gradient of row i toward a neighbour at
    reference separation ``Xv = X_i - X_j`` (one expression for g_ij and, from j's side,
    g_ji, so that the two rows of a pair hold the same numbers)."""
    dim = Xv.shape[0]
    for b in range(dim):
        s = 0.0
        for a in range(dim):
            s += Binv[i, b, a] * (Fk * Xv[a])
        out[c, b] = V * s


@njit(cache=True, parallel=True)
def tl_stress(solid, isolated, x, v, T, m, rho_free, T_free, F_prev, ref_start, ref_idx, g_own,
              bulk, shear_mod, alpha_lin, nu_visc, out_F, out_Fr, out_Q, out_p, out_S, out_rho):
    """Deformation gradient, stresses and density of every solid row (module docstring).

    solid, isolated : (n,) int8;  x, v : (n, dim) float64 m, m/s;  T : (n,) K;  m : (n,) kg;
    rho_free : (n,) kg/m^3, T_free : (n,) K — the stress-free state (``update_solid_state``);
    F_prev : (n, dim, dim) — F at the reference;  ref_start, ref_idx, g_own: :func:`tl_reference`;
    bulk, shear_mod : Pa (K, mu);  alpha_lin : 1/K;  nu_visc : m^2/s — the Kelvin-Voigt
    viscosity over the density, ``eta / rho = alpha c h / (2 (dim + 2))`` (0: none).
    Writes on solid rows: out_F (n, dim, dim) — F;  out_Fr (n, dim, dim) — F_rel = F F_prev^-1,
    the deformation since the reference (the hourglass term's);
    out_Q (n, dim, dim) N m — V0 P F_prev^T / J_prev;
    out_p (n,) Pa, out_S (n, dim, dim) Pa — pressure and deviator of F S F^T / J;
    out_rho (n,) kg/m^3 — rho_free / J.
    """
    n, dim = x.shape
    for i in prange(n):
        if not solid[i]:
            continue
        Fr = np.zeros((dim, dim))
        Fd = np.zeros((dim, dim))
        if not isolated[i]:
            for kk in range(ref_start[i], ref_start[i + 1]):
                j = ref_idx[kk]
                for a in range(dim):
                    xa = x[j, a] - x[i, a]
                    va = v[j, a] - v[i, a]
                    for b in range(dim):
                        Fr[a, b] += xa * g_own[kk, b]
                        Fd[a, b] += va * g_own[kk, b]
        else:
            for a in range(dim):
                Fr[a, a] = 1.0
        F = np.zeros((dim, dim))
        Fdot = np.zeros((dim, dim))
        for a in range(dim):
            for b in range(dim):
                out_Fr[i, a, b] = Fr[a, b]
                s = 0.0
                sd = 0.0
                for c in range(dim):
                    s += Fr[a, c] * F_prev[i, c, b]
                    sd += Fd[a, c] * F_prev[i, c, b]
                F[a, b] = s
                Fdot[a, b] = sd
                out_F[i, a, b] = s
        # Green strain and St Venant-Kirchhoff with the thermal strain
        E = np.empty((dim, dim))
        trE = 0.0
        for a in range(dim):
            for b in range(dim):
                s = 0.0
                for c in range(dim):
                    s += F[c, a] * F[c, b]
                E[a, b] = 0.5 * s
            E[a, a] -= 0.5
            trE += E[a, a]
        beta = 1.0 + alpha_lin * (T[i] - T_free[i])
        e_th = 0.5 * (beta * beta - 1.0)
        S2 = np.empty((dim, dim))
        for a in range(dim):
            for b in range(dim):
                S2[a, b] = 2.0 * shear_mod * E[a, b]
            S2[a, a] += bulk * (trE - dim * e_th) - 2.0 * shear_mod * trE / dim
        Finv = np.empty((dim, dim))
        ok = invert(F, Finv)
        if dim == 2:
            J = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
        else:
            J = (F[0, 0] * (F[1, 1] * F[2, 2] - F[1, 2] * F[2, 1])
                 - F[0, 1] * (F[1, 0] * F[2, 2] - F[1, 2] * F[2, 0])
                 + F[0, 2] * (F[1, 0] * F[2, 1] - F[1, 1] * F[2, 0]))
        rho_i = rho_free[i] / J
        out_rho[i] = rho_i
        P = np.empty((dim, dim))
        for a in range(dim):
            for b in range(dim):
                s = 0.0
                for c in range(dim):
                    s += F[a, c] * S2[c, b]
                P[a, b] = s
        # Cauchy stress of the elastic part: pressure and deviator
        sig = np.empty((dim, dim))
        tr = 0.0
        for a in range(dim):
            for b in range(dim):
                s = 0.0
                for c in range(dim):
                    s += P[a, c] * F[b, c]
                sig[a, b] = s / J
            tr += sig[a, a]
        p = -tr / dim
        out_p[i] = p
        for a in range(dim):
            for b in range(dim):
                out_S[i, a, b] = sig[a, b] + (p if a == b else 0.0)
        if nu_visc > 0.0 and ok:
            # Kelvin-Voigt: P += J (2 eta sym(L)) F^-T, eta = rho nu_visc, L = dF/dt F^-1
            L = np.empty((dim, dim))
            for a in range(dim):
                for b in range(dim):
                    s = 0.0
                    for c in range(dim):
                        s += Fdot[a, c] * Finv[c, b]
                    L[a, b] = s
            coef = J * nu_visc * rho_i
            for a in range(dim):
                for b in range(dim):
                    s = 0.0
                    for c in range(dim):
                        s += (L[a, c] + L[c, a]) * Finv[b, c]
                    P[a, b] += coef * s
        V0 = m[i] / rho_free[i]  # = (m / rho at the reference) / J_prev
        for a in range(dim):
            for b in range(dim):
                s = 0.0
                for c in range(dim):
                    s += P[a, c] * F_prev[i, b, c]
                out_Q[i, a, b] = V0 * s


@njit(cache=True, parallel=True)
def tl_momentum(solid, isolated, x, m, Fr, Q, ref_start, ref_idx, ref_X, g_own, g_mir, hg,
                wall_start, wall_idx, h, w_norm, kernel, w_dp, c2_contact, rho, inv_inertia,
                out_a):
    """Acceleration of every solid row from :func:`tl_stress`'s F and Q (module docstring):
    ``m_i a_i = sum_j (Q_i g_ij - Q_j g_ji) + hourglass + contact``, times inv_inertia.

    solid, isolated : (n,) int8;  x : (n, dim) m;  m : (n,) kg;  Fr, Q : (n, dim, dim) —
    F_rel (the deformation since the reference, whose X_ij the hourglass term compares
    with) and Q of :func:`tl_stress`;
    the reference arrays of :func:`tl_reference`;  h m;  w_norm;  kernel int;  w_dp : W(dx);
    c2_contact : m^2/s^2 (K/rho_s);  rho : (n,) kg/m^3 (the contact's rho_i);
    inv_inertia : 1/s of the mass scaling;  out_a : (n, dim) m/s^2, solid rows written.
    """
    n, dim = x.shape
    r2max = support_radius2(h)
    for i in prange(n):
        if not solid[i]:
            continue
        acc = np.zeros(dim)
        xij = np.empty(dim)
        for kk in range(ref_start[i], ref_start[i + 1]):
            j = np.int64(ref_idx[kk])
            jj = j if solid[j] else np.int64(i)  # a clamp wall: the mirror of i
            for a in range(dim):
                t = 0.0
                for b in range(dim):
                    t += Q[i, a, b] * g_own[kk, b]
                s = 0.0
                for b in range(dim):
                    s += Q[jj, a, b] * g_mir[kk, b]
                acc[a] += t - s
            # hourglass: ((F_i + F_j)/2 X_ij - x_ij) . x_ij with F relative to the reference
            dot = 0.0
            for a in range(dim):
                xij[a] = x[i, a] - x[j, a]
            for a in range(dim):
                e = 0.0
                for b in range(dim):
                    e += (Fr[i, a, b] + Fr[jj, a, b]) * ref_X[kk, b]
                dot += (0.5 * e - xij[a]) * xij[a]
            c = hg[kk] * dot
            for a in range(dim):
                acc[a] += c * xij[a]
        if wall_start[i + 1] > wall_start[i]:
            contact_density = 0.0
            cg = np.zeros(dim)
            for kk in range(wall_start[i], wall_start[i + 1]):
                j = wall_idx[kk]
                r2 = 0.0
                for a in range(dim):
                    xij[a] = x[i, a] - x[j, a]
                    r2 += xij[a] * xij[a]
                if r2 >= r2max:
                    continue
                r = math.sqrt(r2)
                w_over = kernel_w(r, h, w_norm, kernel) - w_dp
                if w_over > 0.0:
                    contact_density += m[j] * w_over
                Fk = kernel_dw_over_r(r, h, w_norm, kernel)
                for a in range(dim):
                    cg[a] += Fk * xij[a] * (m[j] / rho[j])
            if contact_density > 0.0:
                coef = -2.0 * contact_density * c2_contact / rho[i]
                for a in range(dim):
                    acc[a] += coef * cg[a] * m[i]
        inv_m = inv_inertia / m[i]
        for a in range(dim):
            out_a[i, a] = acc[a] * inv_m


@njit(cache=True, parallel=True)
def tl_substep_predict(x, v, a, a_slow, solid, dt, v_start, x_ref, out_disp2):
    """Predict of one TL substep: ``v_start = v``, with ``A = a + a_slow``
    ``x += dt v + dt^2/2 A``, ``v += dt A``, ``out_disp2 = |x - x_ref|^2`` on solid rows
    (``elastic_solid.solid_substep_predict`` without rho and S, which the TL stress gives)."""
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


@njit(cache=True, parallel=True)
def tl_substep_correct(v, v_start, a0, a1, a_slow, solid, dt):
    """Correct of one TL substep: ``v = v_start + dt/2 (a0 + a1) + dt a_slow`` on solid rows."""
    n, dim = v.shape
    hdt = 0.5 * dt
    for i in prange(n):
        if not solid[i]:
            continue
        for d in range(dim):
            v[i, d] = v_start[i, d] + hdt * (a0[i, d] + a1[i, d]) + dt * a_slow[i, d]


@njit(cache=True)
def carry_deformation(in_ref, solid, F, F_prev):
    """At a reference update: ``F_prev = F`` on rows that were in the old reference and are
    solid now (the deformation so far), ``F_prev = I`` on rows that have just become solid
    (stress free where they froze); returns the count of the latter.

    in_ref, solid : (n,) int8;  F, F_prev : (n, dim, dim)."""
    n = solid.shape[0]
    dim = F.shape[1]
    fresh = 0
    for i in range(n):
        if not solid[i]:
            continue
        if in_ref[i]:
            for a in range(dim):
                for b in range(dim):
                    F_prev[i, a, b] = F[i, a, b]
        else:
            fresh += 1
            for a in range(dim):
                for b in range(dim):
                    F_prev[i, a, b] = 1.0 if a == b else 0.0
    return fresh


# ----------------------------------------------------------------------------- 3D, in scalars
@njit(cache=True)
def _mm(a, b):
    """Product of two 3x3 matrices held as row-major 9-tuples."""
    return (a[0] * b[0] + a[1] * b[3] + a[2] * b[6], a[0] * b[1] + a[1] * b[4] + a[2] * b[7],
            a[0] * b[2] + a[1] * b[5] + a[2] * b[8],
            a[3] * b[0] + a[4] * b[3] + a[5] * b[6], a[3] * b[1] + a[4] * b[4] + a[5] * b[7],
            a[3] * b[2] + a[4] * b[5] + a[5] * b[8],
            a[6] * b[0] + a[7] * b[3] + a[8] * b[6], a[6] * b[1] + a[7] * b[4] + a[8] * b[7],
            a[6] * b[2] + a[7] * b[5] + a[8] * b[8])


@njit(cache=True)
def _tr(a):
    """Transpose of a row-major 9-tuple."""
    return (a[0], a[3], a[6], a[1], a[4], a[7], a[2], a[5], a[8])


@njit(cache=True)
def _row9(A, i):
    """Row i of an (n, 3, 3) array as a row-major 9-tuple."""
    return (A[i, 0, 0], A[i, 0, 1], A[i, 0, 2], A[i, 1, 0], A[i, 1, 1], A[i, 1, 2],
            A[i, 2, 0], A[i, 2, 1], A[i, 2, 2])


@njit(cache=True)
def _store9(A, i, a):
    A[i, 0, 0], A[i, 0, 1], A[i, 0, 2] = a[0], a[1], a[2]
    A[i, 1, 0], A[i, 1, 1], A[i, 1, 2] = a[3], a[4], a[5]
    A[i, 2, 0], A[i, 2, 1], A[i, 2, 2] = a[6], a[7], a[8]


@njit(cache=True, parallel=True)
def tl_stress_3d(solid, isolated, x, v, T, m, rho_free, T_free, F_prev, ref_start, ref_idx,
                 g_own, bulk, shear_mod, alpha_lin, nu_visc, out_F, out_Fr, out_Q, out_p,
                 out_S, out_rho):
    """:func:`tl_stress` in 3D with the sums and the per-particle algebra in scalars (no heap
    arrays per particle); the same formulas, equal to round-off
    (``tests/physics/test_elastic_total_lagrangian.py``).  Arguments as :func:`tl_stress`."""
    n = x.shape[0]
    for i in prange(n):
        if not solid[i]:
            continue
        f0 = f1 = f2 = f3 = f4 = f5 = f6 = f7 = f8 = 0.0
        d0 = d1 = d2 = d3 = d4 = d5 = d6 = d7 = d8 = 0.0
        if isolated[i]:
            f0 = f4 = f8 = 1.0
        else:
            xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
            vi0, vi1, vi2 = v[i, 0], v[i, 1], v[i, 2]
            for kk in range(ref_start[i], ref_start[i + 1]):
                j = ref_idx[kk]
                g0, g1, g2 = g_own[kk, 0], g_own[kk, 1], g_own[kk, 2]
                a0 = x[j, 0] - xi0
                a1 = x[j, 1] - xi1
                a2 = x[j, 2] - xi2
                f0 += a0 * g0
                f1 += a0 * g1
                f2 += a0 * g2
                f3 += a1 * g0
                f4 += a1 * g1
                f5 += a1 * g2
                f6 += a2 * g0
                f7 += a2 * g1
                f8 += a2 * g2
                b0 = v[j, 0] - vi0
                b1 = v[j, 1] - vi1
                b2 = v[j, 2] - vi2
                d0 += b0 * g0
                d1 += b0 * g1
                d2 += b0 * g2
                d3 += b1 * g0
                d4 += b1 * g1
                d5 += b1 * g2
                d6 += b2 * g0
                d7 += b2 * g1
                d8 += b2 * g2
        Fr = (f0, f1, f2, f3, f4, f5, f6, f7, f8)
        Fp = _row9(F_prev, i)
        F = _mm(Fr, Fp)
        _store9(out_Fr, i, Fr)
        _store9(out_F, i, F)
        C = _mm(_tr(F), F)
        e0, e4, e8 = 0.5 * (C[0] - 1.0), 0.5 * (C[4] - 1.0), 0.5 * (C[8] - 1.0)
        trE = e0 + e4 + e8
        beta = 1.0 + alpha_lin * (T[i] - T_free[i])
        e_th = 0.5 * (beta * beta - 1.0)
        mu2 = 2.0 * shear_mod
        iso = bulk * (trE - 3.0 * e_th) - mu2 * trE / 3.0
        S2 = (mu2 * e0 + iso, mu2 * 0.5 * C[1], mu2 * 0.5 * C[2],
              mu2 * 0.5 * C[3], mu2 * e4 + iso, mu2 * 0.5 * C[5],
              mu2 * 0.5 * C[6], mu2 * 0.5 * C[7], mu2 * e8 + iso)
        c00 = F[4] * F[8] - F[5] * F[7]
        c01 = F[5] * F[6] - F[3] * F[8]
        c02 = F[3] * F[7] - F[4] * F[6]
        J = F[0] * c00 + F[1] * c01 + F[2] * c02
        rho_i = rho_free[i] / J
        out_rho[i] = rho_i
        P = _mm(F, S2)
        sig = _mm(P, _tr(F))
        inv_J = 1.0 / J
        p = -(sig[0] + sig[4] + sig[8]) * inv_J / 3.0
        out_p[i] = p
        out_S[i, 0, 0] = sig[0] * inv_J + p
        out_S[i, 0, 1] = sig[1] * inv_J
        out_S[i, 0, 2] = sig[2] * inv_J
        out_S[i, 1, 0] = sig[3] * inv_J
        out_S[i, 1, 1] = sig[4] * inv_J + p
        out_S[i, 1, 2] = sig[5] * inv_J
        out_S[i, 2, 0] = sig[6] * inv_J
        out_S[i, 2, 1] = sig[7] * inv_J
        out_S[i, 2, 2] = sig[8] * inv_J + p
        if nu_visc > 0.0 and J > 0.0:
            Finv = (c00 * inv_J, (F[2] * F[7] - F[1] * F[8]) * inv_J,
                    (F[1] * F[5] - F[2] * F[4]) * inv_J,
                    c01 * inv_J, (F[0] * F[8] - F[2] * F[6]) * inv_J,
                    (F[2] * F[3] - F[0] * F[5]) * inv_J,
                    c02 * inv_J, (F[1] * F[6] - F[0] * F[7]) * inv_J,
                    (F[0] * F[4] - F[1] * F[3]) * inv_J)
            L = _mm((d0, d1, d2, d3, d4, d5, d6, d7, d8), _mm(Fp, Finv))
            Lt = _tr(L)
            Ls = (L[0] + Lt[0], L[1] + Lt[1], L[2] + Lt[2], L[3] + Lt[3], L[4] + Lt[4],
                  L[5] + Lt[5], L[6] + Lt[6], L[7] + Lt[7], L[8] + Lt[8])
            Pv = _mm(Ls, _tr(Finv))
            coef = J * nu_visc * rho_i
            P = (P[0] + coef * Pv[0], P[1] + coef * Pv[1], P[2] + coef * Pv[2],
                 P[3] + coef * Pv[3], P[4] + coef * Pv[4], P[5] + coef * Pv[5],
                 P[6] + coef * Pv[6], P[7] + coef * Pv[7], P[8] + coef * Pv[8])
        V0 = m[i] / rho_free[i]
        Q = _mm(P, _tr(Fp))
        _store9(out_Q, i, (V0 * Q[0], V0 * Q[1], V0 * Q[2], V0 * Q[3], V0 * Q[4], V0 * Q[5],
                           V0 * Q[6], V0 * Q[7], V0 * Q[8]))


@njit(cache=True, parallel=True)
def tl_momentum_3d(solid, isolated, x, m, Fr, Q, ref_start, ref_idx, ref_X, g_own, g_mir, hg,
                   wall_start, wall_idx, h, w_norm, kernel, w_dp, c2_contact, rho, inv_inertia,
                   out_a):
    """:func:`tl_momentum` in 3D with the pair sums in scalars; the same operations in the same
    order per pair, so the pair terms stay antisymmetric bit for bit.  Arguments as
    :func:`tl_momentum`."""
    n = x.shape[0]
    r2max = support_radius2(h)
    for i in prange(n):
        if not solid[i]:
            continue
        ac0 = ac1 = ac2 = 0.0
        q0, q1, q2, q3, q4, q5, q6, q7, q8 = _row9(Q, i)
        r0, r1, r2_, r3, r4, r5, r6, r7, r8 = _row9(Fr, i)
        xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
        for kk in range(ref_start[i], ref_start[i + 1]):
            j = np.int64(ref_idx[kk])
            jj = j if solid[j] else np.int64(i)
            go0, go1, go2 = g_own[kk, 0], g_own[kk, 1], g_own[kk, 2]
            gm0, gm1, gm2 = g_mir[kk, 0], g_mir[kk, 1], g_mir[kk, 2]
            t0 = q0 * go0 + q1 * go1 + q2 * go2
            t1 = q3 * go0 + q4 * go1 + q5 * go2
            t2 = q6 * go0 + q7 * go1 + q8 * go2
            s0 = Q[jj, 0, 0] * gm0 + Q[jj, 0, 1] * gm1 + Q[jj, 0, 2] * gm2
            s1 = Q[jj, 1, 0] * gm0 + Q[jj, 1, 1] * gm1 + Q[jj, 1, 2] * gm2
            s2 = Q[jj, 2, 0] * gm0 + Q[jj, 2, 1] * gm1 + Q[jj, 2, 2] * gm2
            ac0 += t0 - s0
            ac1 += t1 - s1
            ac2 += t2 - s2
            X0, X1, X2 = ref_X[kk, 0], ref_X[kk, 1], ref_X[kk, 2]
            x0 = xi0 - x[j, 0]
            x1 = xi1 - x[j, 1]
            x2 = xi2 - x[j, 2]
            e0 = (r0 + Fr[jj, 0, 0]) * X0 + (r1 + Fr[jj, 0, 1]) * X1 + (r2_ + Fr[jj, 0, 2]) * X2
            e1 = (r3 + Fr[jj, 1, 0]) * X0 + (r4 + Fr[jj, 1, 1]) * X1 + (r5 + Fr[jj, 1, 2]) * X2
            e2 = (r6 + Fr[jj, 2, 0]) * X0 + (r7 + Fr[jj, 2, 1]) * X1 + (r8 + Fr[jj, 2, 2]) * X2
            dot = (0.5 * e0 - x0) * x0 + (0.5 * e1 - x1) * x1 + (0.5 * e2 - x2) * x2
            c = hg[kk] * dot
            ac0 += c * x0
            ac1 += c * x1
            ac2 += c * x2
        if wall_start[i + 1] > wall_start[i]:
            contact_density = 0.0
            cg0 = cg1 = cg2 = 0.0
            for kk in range(wall_start[i], wall_start[i + 1]):
                j = wall_idx[kk]
                x0 = xi0 - x[j, 0]
                x1 = xi1 - x[j, 1]
                x2 = xi2 - x[j, 2]
                rr = x0 * x0 + x1 * x1 + x2 * x2
                if rr >= r2max:
                    continue
                r = math.sqrt(rr)
                w_over = kernel_w(r, h, w_norm, kernel) - w_dp
                if w_over > 0.0:
                    contact_density += m[j] * w_over
                g = kernel_dw_over_r(r, h, w_norm, kernel) * (m[j] / rho[j])
                cg0 += g * x0
                cg1 += g * x1
                cg2 += g * x2
            if contact_density > 0.0:
                coef = -2.0 * contact_density * c2_contact / rho[i] * m[i]
                ac0 += coef * cg0
                ac1 += coef * cg1
                ac2 += coef * cg2
        inv_m = inv_inertia / m[i]
        out_a[i, 0] = ac0 * inv_m
        out_a[i, 1] = ac1 * inv_m
        out_a[i, 2] = ac2 * inv_m
