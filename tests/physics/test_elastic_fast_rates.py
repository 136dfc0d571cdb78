"""The 3D fast rates of the elastic solid's substeps against the general kernel, bit for bit.

``solid_internal_rates_3d`` (``sph_server.solid.elastic_solid``) is ``solid_rates`` with
``pairs = PAIRS_INTERNAL`` in 3D with the pair sums in scalars; it must give the same bits
(the substeps of every 3D elastic weld run through it). The state is a perturbed block of
solid particles with a wall below and liquid particles beside it, random velocities,
deviatoric stresses and densities (compressing and separating pairs, tensile and
compressive stresses, so the artificial viscosity and stress both act), on both supports.
"""

from __future__ import annotations

import numpy as np
import pytest

from sph_server.base.kernels import WENDLAND_C2, CUBIC_SPLINE, kernel_sigma, kernel_w
from sph_server.base.neighbours import build_cell_list
from sph_server.solid.elastic_solid import (PAIRS_INTERNAL, SUPPORT_CLAMP, SUPPORT_CONTACT,
                                            elastic_stress, solid_internal_rates_3d,
                                            solid_rates)


def _state(seed):
    rng = np.random.default_rng(seed)
    dx = 1.0e-4
    g = np.arange(6) * dx
    x = np.array(np.meshgrid(g, g, g - 3 * dx, indexing="ij")).reshape(3, -1).T.copy()
    n = x.shape[0]
    kind = np.zeros(n, np.int8)  # 0 solid, 1 liquid, 2 wall
    kind[x[:, 2] < -1.5 * dx] = 2
    kind[(x[:, 0] > 3.5 * dx) & (kind == 0)] = 1
    x[kind != 2] += rng.normal(0.0, 0.08 * dx, (np.count_nonzero(kind != 2), 3))
    v = rng.normal(0.0, 0.5, (n, 3))
    v[kind == 2] = 0.0
    rho = 7874.0 * (1.0 + rng.normal(0.0, 1e-3, n))
    m = 7874.0 * dx ** 3 * np.ones(n)
    A = rng.normal(0.0, 1e8, (n, 3, 3))
    S = 0.5 * (A + A.transpose(0, 2, 1))
    S -= np.trace(S, axis1=1, axis2=2)[:, None, None] / 3.0 * np.eye(3)
    T = 300.0 + rng.uniform(0.0, 500.0, n)
    return dx, x, v, m, rho, S, T, kind


@pytest.mark.parametrize("support", [SUPPORT_CLAMP, SUPPORT_CONTACT])
@pytest.mark.parametrize("kernel", [WENDLAND_C2, CUBIC_SPLINE])
@pytest.mark.parametrize("seed", [0, 1])
def test_fast_rates_bit_for_bit(support, kernel, seed):
    dx, x, v, m, rho, S, T, kind = _state(seed)
    n = x.shape[0]
    h = 1.3 * dx
    w_norm = kernel_sigma(h, 3, kernel)
    start, idx = build_cell_list(x, 2.0 * h * 1.25)
    idx = idx.copy()
    solid = (kind == 0).astype(np.int8)
    S[solid == 0] = 0.0
    mobile = (kind == 1).astype(np.int8)
    rho_free = np.where(solid == 1, rho * (1.0 + 2e-3), 0.0)
    T_free = np.full(n, 300.0)
    K, mu, rho_s = 1.7e11, 8.2e10, 7874.0
    p, sig, R = np.zeros(n), np.zeros((n, 3, 3)), np.zeros((n, 3, 3))
    elastic_stress(rho, S, T, solid, rho_free, T_free, K / rho_s, 1.2e-5, 0.3, p, sig, R)
    assert np.any(R != 0.0) and np.any(p < 0.0) and np.any(p > 0.0)
    w_dp = kernel_w(dx, h, w_norm, kernel)
    w_ref = np.full(n, w_dp)
    w_ref[:: 7] *= 1.3  # a few rows activated closer than dx
    args = (h, kernel, w_norm, mu, 5900.0, 1.0, 4.0, w_dp, w_ref)
    inv_inertia = 1.0 / 64.0
    out = [np.full((n, 3), 7.0), np.full(n, 7.0), np.full((n, 3, 3), 7.0)]
    ref = [a.copy() for a in out]
    e1, e2 = np.empty(0), np.empty((0, 0))
    solid_rates(x, v, m, rho, S, sig, R, solid, mobile, e1, e1, e2, start, idx, *args,
                150.0, 0.1, 1e-6, np.array([0.0, 0.0, -9.81]), inv_inertia, PAIRS_INTERNAL,
                support, K / rho_s, *ref)
    scratch = np.empty((n, 3, 3))
    solid_internal_rates_3d(x, v, m, rho, S, sig, R, solid, mobile, start, idx, *args,
                            inv_inertia, support, K / rho_s, scratch, *out)
    assert np.count_nonzero(ref[0][solid == 1]) > 0
    for a, b in zip(out, ref):
        assert a.tobytes() == b.tobytes()
