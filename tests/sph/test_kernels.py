"""Kernel properties: normalisation by quadrature, lattice moments, gradient vs finite
differences — Wendland C2 and cubic spline, 2D and 3D."""

import itertools
import math

import numpy as np
import pytest
from scipy.integrate import quad

from sph_server.base.kernels import (CUBIC_SPLINE, WENDLAND_C2, kernel_code, kernel_dw_over_r,
                                kernel_sigma, kernel_w)

KERNELS = [WENDLAND_C2, CUBIC_SPLINE]


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("dim", [2, 3])
def test_normalisation_by_quadrature(kernel, dim):
    """Integral of W over its support is 1 (independent radial quadrature)."""
    h = 0.37
    s = kernel_sigma(h, dim, kernel)
    shell = (lambda r: 2 * math.pi * r) if dim == 2 else (lambda r: 4 * math.pi * r * r)
    total, _ = quad(lambda r: kernel_w(r, h, s, kernel) * shell(r), 0, 2 * h,
                    points=[h], epsabs=1e-13)
    assert total == pytest.approx(1.0, abs=1e-10)
    assert kernel_w(2 * h, h, s, kernel) == 0.0
    assert kernel_w(2.5 * h, h, s, kernel) == 0.0


@pytest.mark.parametrize("kernel", KERNELS)
def test_gradient_matches_finite_difference(kernel):
    h, s = 1.0, kernel_sigma(1.0, 3, kernel)
    for r in np.linspace(0.05, 1.95, 39):
        eps = 1e-6
        fd = (kernel_w(r + eps, h, s, kernel) - kernel_w(r - eps, h, s, kernel)) / (2 * eps)
        assert kernel_dw_over_r(r, h, s, kernel) * r == pytest.approx(fd, rel=1e-6, abs=1e-9)


def _lattice_sums(dim, kernel, h_over_dx, offset):
    """Sums over a lattice around a point displaced by ``offset`` (in dx) from a node."""
    dx = 1.0
    h = h_over_dx * dx
    s = kernel_sigma(h, dim, kernel)
    n = int(math.ceil(2 * h_over_dx)) + 2
    x_i = np.asarray(offset, dtype=float)[:dim] * dx
    unity = 0.0
    grad = np.zeros(dim)
    second = np.zeros((dim, dim))
    for idx in itertools.product(range(-n, n + 1), repeat=dim):
        x_j = np.array(idx, dtype=float) * dx
        xij = x_i - x_j
        r = float(np.linalg.norm(xij))
        unity += dx ** dim * kernel_w(r, h, s, kernel)
        g = kernel_dw_over_r(r, h, s, kernel) * xij
        grad += dx ** dim * g
        second += dx ** dim * np.outer(-xij, g)  # sum V_j (x_j - x_i) grad_i W_ij = I
    return unity, grad, second


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("dim", [2, 3])
def test_lattice_partition_of_unity_and_moments(kernel, dim):
    """On a regular lattice: sum V W = 1, sum V grad W = 0, sum V x_ji grad W = I.

    At h/dx = 1.3 the discrete sums are within 1.5 % (unity) and 3 % (second moment) of
    the continuous values (measured: Wendland 2D 1.05 % / 2.6 %), and at h/dx = 2 within
    0.2 %: the error falls as the kernel is sampled more finely."""
    for hdx, tol_unity, tol_second in ((1.3, 0.015, 0.03), (2.0, 0.002, 0.002)):
        unity, grad, second = _lattice_sums(dim, kernel, hdx, (0.0, 0.0, 0.0))
        assert abs(unity - 1.0) < tol_unity
        assert np.max(np.abs(grad)) < 1e-12  # symmetric stencil: exactly zero
        assert np.allclose(second, np.eye(dim), atol=tol_second)
    # off-node point: the first moment of the gradient is no longer zero by symmetry,
    # but stays small
    unity, grad, _ = _lattice_sums(dim, kernel, 1.3, (0.3, 0.2, 0.1))
    assert abs(unity - 1.0) < 0.03
    assert np.max(np.abs(grad)) < 0.05


def test_kernel_code_names():
    assert kernel_code("wendland_c2") == WENDLAND_C2
    assert kernel_code("cubic_spline") == CUBIC_SPLINE
    with pytest.raises(ValueError, match="unknown kernel 'gauss'"):
        kernel_code("gauss")


def test_pair_geometry_helpers_against_numpy():
    """support_radius2 = (2h)², and distance2 / offset2 / norm2 (the pair loops' geometry)
    against numpy, bit for bit for the summation order d = 0 .. dim-1."""
    from sph_server.base.kernels import SUPPORT_FACTOR, distance2, norm2, offset2, support_radius2

    h = 1.3e-5
    assert support_radius2(h) == pytest.approx((SUPPORT_FACTOR * h) ** 2, rel=1e-15)
    rng = np.random.default_rng(7)
    for dim in (2, 3):
        x = rng.normal(size=(5, dim))
        y = rng.normal(size=(4, dim))
        out = np.empty(dim)
        for i in range(5):
            assert norm2(x, i) == pytest.approx(float(x[i] @ x[i]), rel=1e-15)
            for j in range(4):
                d = x[i] - y[j]
                assert distance2(x, i, y, j) == pytest.approx(float(d @ d), rel=1e-15)
                r2 = offset2(x, i, 2, out)          # x_i − x_2
                np.testing.assert_array_equal(out, x[i] - x[2])
                assert r2 == distance2(x, i, x, 2)
