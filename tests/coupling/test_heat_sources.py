"""Heat sources from triangle intensities (paper eqs. 8-10): power conservation and booking."""

import numpy as np
import pytest

from sph_server.heat_sources import (accumulate_sources, deposit,
                                     triangle_centroids_areas)


def random_case(seed, n=3000, n_tri=400, dim=3):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, 1e-3, (n, dim))
    m = rng.uniform(0.5, 2.0, n) * 1e-9
    rho = rng.uniform(6000.0, 8000.0, n)
    recv = rng.random(n) < 0.8
    tri = rng.uniform(-0.2e-3, 1.2e-3, (n_tri, 3, 3))
    tri[:, :, :] = tri[:, :1, :] + 0.05 * (tri - tri[:, :1, :])  # small triangles
    cen, area = triangle_centroids_areas(tri)
    intensity = rng.lognormal(np.log(1e8), 3.0, n_tri)
    intensity[rng.random(n_tri) < 0.1] = rng.uniform(0, 100.0, 1)  # some below 100 W/m2
    return x, m, rho, recv, cen[:, :dim], area, intensity


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("min_reach", [0.0, 3e-5])
def test_power_conserved_and_lost_booked(seed, min_reach):
    x, m, rho, recv, cen, area, inten = random_case(seed)
    q = np.full(len(x), np.nan)
    res = deposit(cen, area, inten, x, m, rho, recv, q, min_reach=min_reach)
    kept = (inten >= 100.0) & (area > 0)
    p_kept = np.sum(inten[kept] * area[kept])
    # what the particles got plus what was booked lost equals the kept power
    assert abs(np.dot(m, q) + res.lost_W - p_kept) <= 1e-9 * p_kept
    assert abs(res.deposited_W - np.dot(m, q)) <= 1e-12 * p_kept
    assert res.n_kept == kept.sum() and res.n_skipped == (~kept).sum()
    np.testing.assert_allclose(res.below_threshold_W, np.sum((inten * area)[~kept]), rtol=1e-12)
    assert np.all(q[~recv] == 0.0) and np.all(q >= 0.0)
    # the case must actually exercise both paths
    assert res.n_unreached > 0 and res.deposited_W > 0


def brute_force(cen, area, inten, x, m, rho, recv, threshold=100.0, min_reach=0.0):
    """Direct eqs. 8-10, all pairs, independent of cKDTree and the numba accumulation."""
    q = np.zeros(len(x))
    lost = 0.0
    for s in range(len(area)):   # loop over sources, reference only
        if inten[s] < threshold or area[s] <= 0:
            continue
        reach = max(2.0 * np.sqrt(area[s] / np.pi), min_reach)
        near = recv & (np.linalg.norm(x - cen[s], axis=1) < reach)
        if not near.any():
            lost += inten[s] * area[s]
            continue
        zeta = np.sum(m[near] / rho[near])
        q[near] += inten[s] * area[s] / (rho[near] * zeta)
    return q, lost


@pytest.mark.parametrize("dim", [2, 3])
def test_matches_brute_force(dim):
    x, m, rho, recv, cen, area, inten = random_case(7, n=800, n_tri=150, dim=dim)
    q = np.empty(len(x))
    res = deposit(cen, area, inten, x, m, rho, recv, q, min_reach=2e-5)
    q_ref, lost_ref = brute_force(cen, area, inten, x, m, rho, recv, min_reach=2e-5)
    np.testing.assert_allclose(q, q_ref, rtol=1e-12, atol=0)
    np.testing.assert_allclose(res.lost_W, lost_ref, rtol=1e-12)


def test_single_triangle_eq10_by_hand():
    """One triangle of area 2e-10 m2 over a 3-particle cluster: q_j = I A / (rho_j zeta)."""
    tri = np.array([[[0, 0, 0], [2e-5, 0, 0], [0, 2e-5, 0]]], dtype=float)
    cen, area = triangle_centroids_areas(tri)
    assert area[0] == pytest.approx(2e-10, rel=1e-14)
    r_s = np.sqrt(2e-10 / np.pi)
    x = cen + np.array([[0, 0, -0.5 * r_s], [0, 0, -1.9 * r_s], [0, 0, -2.1 * r_s]])
    m = np.array([1e-9, 2e-9, 1e-9])
    rho = np.array([7000.0, 8000.0, 7000.0])
    q = np.empty(3)
    res = deposit(cen, area, np.array([1e10]), x, m, rho, np.ones(3, bool), q)
    zeta = 1e-9 / 7000 + 2e-9 / 8000
    np.testing.assert_allclose(q, [1e10 * 2e-10 / (7000 * zeta), 1e10 * 2e-10 / (8000 * zeta), 0],
                               rtol=1e-13)
    assert res.deposited_W == pytest.approx(2.0, rel=1e-13) and res.lost_W == 0.0


def test_threshold_and_degenerate_triangles():
    tri = np.zeros((4, 3, 3))
    tri[0] = [[0, 0, 0], [1e-5, 0, 0], [0, 1e-5, 0]]
    tri[1] = tri[0] + [2e-5, 0, 0]
    tri[2] = [[0, 0, 0], [1e-5, 0, 0], [2e-5, 0, 0]]        # collinear: zero area
    tri[3] = [[3e-5, 3e-5, 0]] * 3                           # a point
    cen, area = triangle_centroids_areas(tri)
    assert area[2] == 0 and area[3] == 0
    x = cen.copy()          # a particle exactly at every centroid
    m = np.full(4, 1e-9)
    rho = np.full(4, 7e3)
    q = np.empty(4)
    inten = np.array([99.999, 100.0, 1e9, 1e9])
    with np.errstate(all="raise"):
        res = deposit(cen, area, inten, x, m, rho, np.ones(4, bool), q)
    assert res.n_kept == 1 and res.n_skipped == 3 and res.n_unreached == 0
    assert q[0] == 0 and q[1] > 0 and q[2] == 0 and q[3] == 0
    np.testing.assert_allclose(res.deposited_W, 100.0 * area[1], rtol=1e-12)
    np.testing.assert_allclose(res.below_threshold_W, 99.999 * area[0], rtol=1e-12)


def test_walls_do_not_receive_and_unreached_is_lost():
    tri = np.array([[[0, 0, 0], [1e-5, 0, 0], [0, 1e-5, 0]]], dtype=float)
    cen, area = triangle_centroids_areas(tri)
    x = cen.copy()
    q = np.empty(1)
    res = deposit(cen, area, np.array([1e9]), x, np.ones(1), np.ones(1),
                  np.zeros(1, bool), q)
    assert q[0] == 0 and res.deposited_W == 0
    assert res.lost_W == pytest.approx(1e9 * area[0], rel=1e-14) and res.n_unreached == 1


def test_numba_accumulation_matches_py_func():
    rng = np.random.default_rng(0)
    src = rng.integers(0, 20, 500)
    dst = rng.integers(0, 100, 500)
    p = rng.random(20)
    m, rho = rng.random(100) + 0.1, rng.random(100) + 1
    z1, q1, z2, q2 = np.empty(20), np.empty(100), np.empty(20), np.empty(100)
    accumulate_sources(src, dst, p, m, rho, z1, q1)
    accumulate_sources.py_func(src, dst, p, m, rho, z2, q2)
    np.testing.assert_allclose(q1, q2, rtol=1e-14)


def test_bad_input_messages():
    cen = np.zeros((1, 3))
    args = (cen, np.ones(1), np.ones(1), np.zeros((2, 3)), np.ones(2), np.ones(2),
            np.ones(2, bool), np.empty(2))
    with pytest.raises(ValueError, match="threshold"):
        deposit(*args, threshold=-1.0)
    with pytest.raises(ValueError, match="rho"):
        deposit(*args[:5], np.array([1.0, 0.0]), *args[6:])
    with pytest.raises(ValueError, match="finite"):
        deposit(cen, np.ones(1), np.array([np.nan]), *args[3:])
    with pytest.raises(ValueError, match="centroids"):
        deposit(np.zeros((1, 2)), *args[1:])


def test_marching_cubes_mesh_needs_min_reach():
    """Documented pitfall: a marching-cubes mesh lies dx/2 outside the particle centres with
    triangles smaller than dx, so the paper's reach 2 r_s finds nobody and all power is
    booked lost; with min_reach = 1.5 dx every watt reaches the top layers."""
    from sph_server.surface_reconstruction import reconstruct_marching_cubes

    from .particle_sets import lattice

    dx = 1e-5
    x = lattice([0, 0, 0], [16 * dx, 16 * dx, 6 * dx], dx)
    vol = np.full(len(x), dx ** 3)
    tri, _ = reconstruct_marching_cubes(x, vol, np.zeros(len(x)), 1.2 * dx, dx / 2,
                                        [3 * dx, 3 * dx, 2 * dx], [13 * dx, 13 * dx, 8 * dx])
    cen, area = triangle_centroids_areas(tri)
    inten = np.full(len(tri), 1e9)
    m, rho = vol * 7000.0, np.full(len(x), 7000.0)
    q = np.empty(len(x))
    res0 = deposit(cen, area, inten, x, m, rho, np.ones(len(x), bool), q)
    assert res0.deposited_W == 0.0
    assert res0.lost_W == pytest.approx(1e9 * area.sum(), rel=1e-12)
    res = deposit(cen, area, inten, x, m, rho, np.ones(len(x), bool), q, min_reach=1.5 * dx)
    assert res.lost_W == 0.0 and res.n_unreached == 0
    assert res.deposited_W == pytest.approx(1e9 * area.sum(), rel=1e-12)
    assert area.sum() == pytest.approx((10 * dx) ** 2, rel=1e-3)   # measured +5.8e-5
    assert np.all(q[x[:, 2] < 4 * dx] == 0.0)      # only the top layers are heated
