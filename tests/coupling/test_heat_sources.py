"""Heat sources from triangle intensities (paper eqs. 8-10): power conservation and booking."""

import numpy as np
import pytest

from sph_server.heat.heat_sources import (accumulate_sources, deposit,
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
    from sph_server.surface.surface_reconstruction import reconstruct_marching_cubes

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


# ---------------------------------------------------------------------------------------------
# follow: a source whose receivers are gone moves along the beam to the first matter

def _lattice(nx, nz, dx, z_top):
    g = (np.arange(nx) - (nx - 1) / 2) * dx
    zs = z_top - np.arange(nz) * dx
    X, Y, Z = np.meshgrid(g, g, zs, indexing="ij")
    return np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])


@pytest.mark.parametrize("gap_layers", [1, 3])
def test_follow_lands_on_the_first_layer_below(gap_layers):
    """Sources on a plane whose top layers were removed land on the first remaining layer,
    exactly gap_layers·dx below; the brute-force answer is the topmost particles in the
    cylinder of each source."""
    dx = 1e-5
    x = _lattice(11, 6, dx, 0.0)
    keep = x[:, 2] < -(gap_layers - 0.5) * dx  # the top gap_layers layers are gone
    x = x[keep]
    n = len(x)
    m, rho = np.full(n, 1e-12), np.full(n, 7000.0)
    rng = np.random.default_rng(5)
    cen = np.column_stack([rng.uniform(-3 * dx, 3 * dx, (40, 2)), np.zeros(40)])
    area = np.full(40, np.pi * (0.45 * dx) ** 2)  # reach 2 r_s = 0.9 dx
    inten = rng.uniform(1e8, 2e8, 40)
    recv = np.ones(n, dtype=bool)
    q_none = np.zeros(n)
    r0 = deposit(cen, area, inten, x, m, rho, recv, q_none)
    assert r0.n_unreached == 40 and r0.deposited_W == 0.0  # the paper's rule: all lost
    q = np.zeros(n)
    r = deposit(cen, area, inten, x, m, rho, recv, q, follow=np.array([0.0, 0.0, -1.0]))
    total = float(np.sum(inten * area))
    assert r.n_followed == 40 and r.n_unreached == 0 and r.lost_W == 0.0
    assert abs(r.deposited_W - total) <= 1e-12 * total and abs(r.followed_W - total) <= 1e-12 * total
    z_first = -gap_layers * dx
    assert r.follow_distance_m == pytest.approx(gap_layers * dx, rel=1e-9)
    # every receiver is in the first remaining layer (reach 0.9 dx < one layer spacing)
    got = q > 0
    assert np.allclose(x[got, 2], z_first)
    # brute force: per source, the particles within 0.9 dx of (c_x, c_y, z_first)
    expect = np.zeros(n, dtype=bool)
    for c in cen:
        expect |= np.linalg.norm(x - [c[0], c[1], z_first], axis=1) < 0.9 * dx
    np.testing.assert_array_equal(got, expect)


def test_follow_ignores_matter_upstream_and_outside_the_path():
    """A particle above the source (upstream) or beside its path is never hit; with no
    matter downstream the power is booked lost."""
    dx = 1e-5
    x = np.array([[0.0, 0.0, 5 * dx],       # upstream, on the axis
                  [3 * dx, 0.0, -2 * dx]])  # downstream but 3 dx off the axis
    m, rho, recv = np.full(2, 1e-12), np.full(2, 7000.0), np.ones(2, dtype=bool)
    q = np.zeros(2)
    r = deposit(np.zeros((1, 3)), np.array([np.pi * (0.5 * dx) ** 2]), np.array([1e9]),
                x, m, rho, recv, q, follow=np.array([0.0, 0.0, -2.0]))
    assert r.n_followed == 0 and r.n_unreached == 1 and r.deposited_W == 0.0
    assert r.lost_W == pytest.approx(1e9 * np.pi * (0.5 * dx) ** 2, rel=1e-12)


def test_follow_in_2d_and_bad_direction():
    dx = 1e-5
    x = np.array([[0.0, -4 * dx], [0.2 * dx, -7 * dx], [5 * dx, -1 * dx]])
    m, rho, recv = np.full(3, 1e-12), np.full(3, 7000.0), np.ones(3, dtype=bool)
    q = np.zeros(3)
    r = deposit(np.zeros((1, 2)), np.array([(0.5 * dx) ** 2 * np.pi]), np.array([1e9]),
                x, m, rho, recv, q, follow=np.array([0.0, -1.0]))
    assert r.n_followed == 1 and q[0] > 0 and q[1] == 0 and q[2] == 0
    assert r.follow_distance_m == pytest.approx(4 * dx)
    for bad in (np.array([0.0, 0.0]), np.array([np.nan, -1.0]), np.array([0.0, 0.0, -1.0])):
        with pytest.raises(ValueError, match="follow"):
            deposit(np.zeros((1, 2)), np.array([1e-10]), np.array([1e9]), x, m, rho, recv, q,
                    follow=bad)


@pytest.mark.parametrize("seed", [0, 1])
def test_follow_keeps_the_power_book(seed):
    """Random case: deposited + lost = kept power with follow as without."""
    x, m, rho, recv, cen, area, inten = random_case(seed)
    q = np.zeros(len(x))
    res = deposit(cen, area, inten, x, m, rho, recv, q, follow=np.array([0.0, 0.0, -1.0]))
    kept = (inten >= 100.0) & (area > 0)
    p_kept = np.sum(inten[kept] * area[kept])
    assert abs(np.dot(m, q) + res.lost_W - p_kept) <= 1e-9 * p_kept
    assert res.n_followed > 0
    assert np.all(q[~recv] == 0.0)


def _follow_brute(centres, reach, d, x_recv):
    """Reference for ``heat_sources._follow``: every receiver tested, no tree; the lateral
    distance and s by the same expressions (lateral basis, products), the test d² <= r²."""
    from sph_server.heat.heat_sources import _lateral_basis

    U = _lateral_basis(d)
    lat, along = x_recv @ U.T, x_recv @ d
    c_lat, a_c = centres @ U.T, centres @ d
    dist = np.zeros(centres.shape[0])
    found = np.zeros(centres.shape[0], dtype=bool)
    for k in range(centres.shape[0]):
        d2 = np.sum((lat - c_lat[k]) ** 2, axis=1)
        s = along - a_c[k]
        ok = (d2 <= reach[k] ** 2) & (s > 0.0)
        if ok.any():
            found[k], dist[k] = True, s[ok].min()
    return found, dist


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("d", [(0.0, 0.0, -1.0), (0.3, -0.2, -1.0)])
def test_follow_search_matches_every_receiver(seed, d):
    """_follow's tree holds only the receivers in the centres' lateral box: the first matter
    found (its distance s*, and whether there is any) is the brute-force one over every
    receiver, bit for bit, with receivers far outside the box and centres with none below."""
    from sph_server.heat.heat_sources import _follow

    rng = np.random.default_rng(seed)
    d = np.asarray(d) / np.linalg.norm(d)
    x = np.concatenate([rng.uniform(0.0, 1e-3, (4000, 3)),  # the plate
                        rng.uniform(5e-3, 6e-3, (500, 3))])  # far away, outside the box
    cen = rng.uniform(0.3e-3, 0.6e-3, (60, 3))
    cen[:, 2] = rng.uniform(0.8e-3, 1.4e-3, 60)  # above the plate, some above all matter
    cen[:5, 2] = -1e-3  # below the plate: nothing downstream
    reach = rng.uniform(1e-5, 6e-5, 60)
    hit, dist = _follow(cen, reach, d, x)
    found, dist_ref = _follow_brute(cen, reach, d, x)
    assert np.array_equal(hit >= 0, found) and found.sum() > 30 and not found[:5].any()
    assert dist.tobytes() == dist_ref.tobytes()
    s_hit = (x[hit[found]] @ d) - (cen[found] @ d)
    assert s_hit.tobytes() == dist[found].tobytes()  # the index returned is a receiver at s*
