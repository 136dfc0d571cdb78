"""Cover-vector / scan-cone surface detection (paper eqs. 11-12) on shapes with known surface.

Ground truth comes from the lattice itself (``lattice_exposure``): a particle is exposed when
a face-neighbour site is empty, buried when all 26 (3D) / 8 (2D) surrounding sites are
filled. Scores are fractions of exposed particles detected as surface (recall) and of buried
particles detected as interior (specificity); the thresholds sit a few per cent under the
values measured when the tests were written, so a regression fails them.
"""

import math

import numpy as np
import pytest

from sph_server.surface.surface_detection import detect_surface, detect_surface_kernel

from .particle_sets import csr_neighbours, lattice, lattice_exposure

DX = 1.0e-5
BLOCK = np.array([16, 16, 8]) * DX
SPHERE_C = np.array([8, 8, 8]) * DX
SPHERE_R = 7.5 * DX
CAV_BOX = np.array([20, 20, 12]) * DX


def block_in(p):
    return np.all((p > 0) & (p < BLOCK), axis=1)


def sphere_in(p):
    return np.linalg.norm(p - SPHERE_C, axis=1) < SPHERE_R


def cavity_in(p):
    """Block with a blind cylindrical hole, radius 4 dx, drilled 6 dx deep from the top."""
    in_box = np.all((p > 0) & (p < CAV_BOX), axis=1)
    rr = np.hypot(p[:, 0] - 10 * DX, p[:, 1] - 10 * DX)
    return in_box & ~((rr < 4 * DX) & (p[:, 2] > 6 * DX))


SHAPES = {"block": (block_in, BLOCK), "sphere": (sphere_in, 2 * SPHERE_C),
          "cavity": (cavity_in, CAV_BOX)}


def shape_set(name, jitter, seed=0):
    inside, hi = SHAPES[name]
    x = lattice([0, 0, 0], hi, DX)
    x = x[inside(x)]
    exposed, buried = lattice_exposure(x, inside, DX)
    rng = np.random.default_rng(seed)
    x = x + jitter * DX * rng.uniform(-1.0, 1.0, x.shape)
    return x, exposed, buried


def scores(x, exposed, buried, radius, theta_deg):
    s, idx = csr_neighbours(x, radius)
    surf, normal = detect_surface(x, s, idx, radius, math.radians(theta_deg))
    return surf[exposed].mean(), (~surf[buried]).mean(), surf, normal


# (shape, theta) -> minimum (recall, specificity) on a 10 %-jittered lattice, radius 2 dx.
# Measured: block 1.000/0.997, 1.000/1.000, 1.000/1.000; sphere 1.000/0.999, 0.989/1.000,
# 0.928/1.000; cavity 1.000/0.998, 0.999/1.000, 0.973/1.000 (theta 60, 90, 120).
JITTERED_MIN = {
    ("block", 60): (0.99, 0.98), ("block", 90): (0.99, 0.99), ("block", 120): (0.99, 0.99),
    ("sphere", 60): (0.99, 0.98), ("sphere", 90): (0.97, 0.99), ("sphere", 120): (0.90, 0.99),
    ("cavity", 60): (0.99, 0.98), ("cavity", 90): (0.98, 0.99), ("cavity", 120): (0.95, 0.99),
}


@pytest.mark.validation
@pytest.mark.parametrize("shape,theta", sorted(JITTERED_MIN))
def test_fraction_correct_jittered(shape, theta):
    x, exposed, buried = shape_set(shape, jitter=0.1)
    recall, spec, _, _ = scores(x, exposed, buried, 2.0 * DX, theta)
    rmin, smin = JITTERED_MIN[(shape, theta)]
    assert recall >= rmin, f"{shape} theta={theta}: exposed->surface {recall:.3f} < {rmin}"
    assert spec >= smin, f"{shape} theta={theta}: buried->interior {spec:.3f} < {smin}"


@pytest.mark.validation
@pytest.mark.parametrize("shape", sorted(SHAPES))
@pytest.mark.parametrize("theta", [60, 90])
def test_perfect_lattice_exact(shape, theta):
    """On an unperturbed lattice every exposed particle is surface and every buried interior."""
    x, exposed, buried = shape_set(shape, jitter=0.0)
    recall, spec, _, _ = scores(x, exposed, buried, 1.5 * DX, theta)
    assert recall == 1.0 and spec == 1.0


def test_known_failure_concave_steps_wide_cone():
    """Documented miss: with theta=120 deg the stair steps of a lattice sphere (concave
    corners) see a neighbour in the wide cone and exposed particles are called interior."""
    x, exposed, buried = shape_set("sphere", jitter=0.0)
    recall, spec, _, _ = scores(x, exposed, buried, 2.0 * DX, 120)
    assert spec == 1.0
    assert 0.85 < recall < 0.95, recall  # measured 0.909


def test_known_failure_irregular_positions_small_radius():
    """Documented miss: jittered particles, radius 1.2 dx (few neighbour directions), theta
    60 deg: most buried particles find no neighbour in their narrow cone -> 'surface'."""
    x, exposed, buried = shape_set("block", jitter=0.1)
    recall, spec, _, _ = scores(x, exposed, buried, 1.2 * DX, 60)
    assert recall > 0.99
    assert spec < 0.5, spec  # measured 0.256
    _, spec120, _, _ = scores(x, exposed, buried, 1.2 * DX, 120)
    assert spec120 > 0.95  # a wider cone repairs it (measured 0.995)


def test_normals_flat_top_and_sphere():
    x, exposed, _ = shape_set("block", jitter=0.0)
    _, _, surf, normal = scores(x, exposed, _, 1.5 * DX, 60)
    top = x[:, 2] > BLOCK[2] - DX
    inner = top & np.all((x[:, :2] > DX) & (x[:, :2] < BLOCK[:2] - DX), axis=1)
    np.testing.assert_allclose(normal[inner], np.tile([0.0, 0.0, 1.0], (inner.sum(), 1)),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(normal[surf], axis=1), 1.0, rtol=1e-12)

    x, exposed, buried = shape_set("sphere", jitter=0.1)
    _, _, surf, normal = scores(x, exposed, buried, 2.0 * DX, 60)
    radial = (x - SPHERE_C) / np.linalg.norm(x - SPHERE_C, axis=1)[:, None]
    cosang = np.sum(normal[surf] * radial[surf], axis=1)
    assert np.median(cosang) > 0.97 and cosang.min() > 0.5, (np.median(cosang), cosang.min())


def test_2d_disc_and_flat_surface():
    dx = DX
    c = np.array([10 * dx, 10 * dx])

    def disc_in(p):
        return np.linalg.norm(p - c, axis=1) < 8.5 * dx

    x = lattice([0, 0], [20 * dx, 20 * dx], dx)
    x = x[disc_in(x)]
    exposed, buried = lattice_exposure(x, disc_in, dx)
    x = x + 0.1 * dx * np.random.default_rng(1).uniform(-1, 1, x.shape)
    s, idx = csr_neighbours(x, 2.0 * dx)
    surf, normal = detect_surface(x, s, idx, 2.0 * dx, math.radians(60))
    assert surf[exposed].mean() > 0.97 and (~surf[buried]).mean() > 0.97
    radial = (x - c) / np.linalg.norm(x - c, axis=1)[:, None]
    assert np.median(np.sum(normal[surf] * radial[surf], axis=1)) > 0.97


def reference_detect(x, radius, theta):
    """Independent numpy implementation of eqs. 11-12 by all-pairs distances."""
    d = x[:, None, :] - x[None, :, :]                # x_i - x_j
    r = np.linalg.norm(d, axis=2)
    nb = (r > 0) & (r < radius)
    unit = np.where(nb[..., None], d / np.where(r > 0, r, 1.0)[..., None], 0.0)
    b = unit.sum(axis=1)
    bn = np.linalg.norm(b, axis=1)
    bhat = b / np.where(bn > 0, bn, 1.0)[:, None]
    cosang = np.einsum("ijk,ik->ij", -unit, bhat)   # (x_j - x_i)/r . b/|b|
    in_cone = nb & (cosang >= math.cos(theta / 2) - 1e-12)
    surface = ~np.any(in_cone, axis=1)
    surface[bn <= 1e-9 * nb.sum(axis=1)] = False
    surface[nb.sum(axis=1) == 0] = True
    return surface, bhat


def test_kernel_matches_reference_and_candidates():
    x, _, _ = shape_set("cavity", jitter=0.15, seed=3)
    x = x[:1500]
    s, idx = csr_neighbours(x, 2.5 * DX)   # list reaches farther than the radius used
    theta = math.radians(75)
    cand = np.random.default_rng(4).random(len(x)) < 0.6
    out_s = np.ones(len(x), dtype=bool)
    out_n = np.full(x.shape, 7.0)
    detect_surface_kernel(x, s, idx, 1.8 * DX, theta, cand, out_s, out_n)
    ref_s, ref_n = reference_detect(x, 1.8 * DX, theta)
    np.testing.assert_array_equal(out_s[cand], ref_s[cand])
    assert not out_s[~cand].any() and np.all(out_n[~cand] == 0.0)
    np.testing.assert_allclose(out_n[cand], ref_n[cand], atol=1e-12)


def test_larger_cone_never_adds_surface_particles():
    """b_i does not depend on theta, so surface(theta2) is a subset of surface(theta1) for
    theta2 > theta1."""
    x, _, _ = shape_set("sphere", jitter=0.2, seed=5)
    s, idx = csr_neighbours(x, 1.6 * DX)
    prev = None
    for th in (30, 60, 90, 120, 150):
        surf, _ = detect_surface(x, s, idx, 1.6 * DX, math.radians(th))
        if prev is not None:
            assert not np.any(surf & ~prev)
        prev = surf


def test_isolated_and_symmetric_particles():
    x = np.array([[0.0, 0.0, 0.0], [5 * DX, 0, 0], [6 * DX, 0, 0], [7 * DX, 0, 0]])
    s, idx = csr_neighbours(x, 1.5 * DX)
    surf, normal = detect_surface(x, s, idx, 1.5 * DX)
    # isolated -> surface; chain ends -> surface; middle of the chain has b = 0 -> interior
    assert surf.tolist() == [True, True, False, True]
    assert np.all(normal[0] == 0) and np.all(normal[2] == 0)
    np.testing.assert_allclose(normal[1], [-1, 0, 0])


def test_bad_input_messages():
    x = np.zeros((4, 3))
    s, idx = csr_neighbours(x + np.arange(4)[:, None] * DX, 1.5 * DX)
    with pytest.raises(ValueError, match="theta_rad"):
        detect_surface(x, s, idx, DX, math.pi)
    with pytest.raises(ValueError, match="radius"):
        detect_surface(x, s, idx, -1.0)
    with pytest.raises(ValueError, match="nbr_start"):
        detect_surface(x, s[:-1], idx, DX)
    with pytest.raises(ValueError, match="x must have shape"):
        detect_surface(np.zeros((4, 4)), s, idx, DX)
