"""The vertex deposit (``coupling.deposit = "vertices"``): a triangle's absorbed power I_s A_s
goes to its three vertex particles, one third each (the lumped nodal load of a linear surface
element, ``sph_server.heat.heat_sources`` module docstring).

References: power conservation (exact up to rounding), a two-triangle mesh by hand, the
booking of gone vertices, and a flat plate under the Gaussian beam traced in-process whose
surface particles each get A(300 K, 0°) × (1/3) Σ over their triangles of the Gaussian
integrated over the triangle (an independent quadrature), within the Monte-Carlo error."""

from pathlib import Path

import numpy as np
import pytest

from sph_server.heat.heat_sources import (accumulate_vertices, deposit_vertices,
                                          triangle_centroids_areas)

DATA = Path(__file__).resolve().parents[1] / "data"


def test_power_conserved_with_gone_vertices():
    rng = np.random.default_rng(3)
    n, n_tri = 500, 800
    x = rng.uniform(0.0, 1e-3, (n, 3))
    m = rng.uniform(0.5, 2.0, n) * 1e-9
    can = rng.random(n) < 0.9
    rows = rng.integers(0, n, (n_tri, 3))
    rows[rng.random((n_tri, 3)) < 0.1] = -1               # deleted vertex particles
    tri = x[np.maximum(rows, 0)]
    cen, area = triangle_centroids_areas(tri)
    intensity = rng.lognormal(np.log(1e8), 2.0, n_tri)
    intensity[:20] = 50.0                                  # below the 100 W/m² threshold
    q = np.zeros(n)
    dep = deposit_vertices(rows, cen, area, intensity, x, m, can, q)
    power = intensity * area
    kept = (intensity >= 100.0) & (area > 0)
    live = (rows >= 0) & can[np.maximum(rows, 0)]
    dead = kept & ~live.any(axis=1)
    assert dead.any() and (live.sum(axis=1) == 2).any()
    assert np.isclose(np.dot(m, q), power[kept & ~dead].sum(), rtol=1e-13, atol=0)
    assert np.isclose(dep.lost_W, power[dead].sum(), rtol=1e-13)
    assert dep.n_unreached == int(dead.sum())
    assert np.isclose(dep.deposited_W + dep.lost_W + dep.below_threshold_W, power.sum(),
                      rtol=1e-13)
    assert np.all(q[~can] == 0.0)
    # the numba kernel against its Python body
    W1, W2 = np.zeros(n), np.zeros(n)
    r0 = np.where(live, rows, 0)
    accumulate_vertices(r0, live, power, W1)
    accumulate_vertices.py_func(r0, live, power, W2)
    assert np.array_equal(W1, W2)


def test_two_triangles_by_hand():
    """Square of side a = 2e-5 m split along its diagonal: vertices 0..3 at the corners, both
    triangles of area a²/2; triangle (0, 1, 2) at 3e9 W/m², (0, 2, 3) at 6e9 W/m²."""
    a = 2e-5
    x = np.array([[0, 0, 0], [a, 0, 0], [a, a, 0], [0, a, 0], [5 * a, 0, 0]], dtype=float)
    m = np.array([1e-9, 2e-9, 3e-9, 4e-9, 5e-9])
    rows = np.array([[0, 1, 2], [0, 2, 3]])
    tri = x[rows]
    cen, area = triangle_centroids_areas(tri)
    intensity = np.array([3e9, 6e9])
    q = np.zeros(5)
    dep = deposit_vertices(rows, cen, area, intensity, x, m, np.ones(5, dtype=bool), q)
    P1, P2 = 3e9 * a * a / 2, 6e9 * a * a / 2              # 0.6 W and 1.2 W
    want_W = np.array([P1 / 3 + P2 / 3, P1 / 3, P1 / 3 + P2 / 3, P2 / 3, 0.0])
    assert np.allclose(q * m, want_W, rtol=1e-14, atol=0)
    assert np.isclose(dep.deposited_W, 1.8, rtol=1e-14)
    # vertex 3 deleted: its third of P2 goes to the triangle's two others, half each
    q2 = np.zeros(5)
    deposit_vertices(np.array([[0, 1, 2], [0, 2, -1]]), cen, area, intensity, x, m,
                     np.ones(5, dtype=bool), q2)
    assert np.allclose(q2 * m, [P1 / 3 + P2 / 2, P1 / 3, P1 / 3 + P2 / 2, 0, 0], rtol=1e-14)
    # a wall (not receiving) vertex likewise
    q3 = np.zeros(5)
    deposit_vertices(rows, cen, area, intensity, x, m, np.array([1, 1, 1, 0, 1], dtype=bool), q3)
    assert np.allclose(q3, q2, rtol=1e-14, atol=0)


def test_triangle_with_no_vertex_left_follows_the_beam_or_is_lost():
    a = 2e-5
    # a triangle at z = 0 whose vertices are gone; particle 3 below its centroid at -3a, 4 off-path
    x = np.array([[0, 0, 0], [a, 0, 0], [0, a, 0], [a / 3, a / 3, -3 * a], [4 * a, 0, -a]])
    m = np.full(5, 1e-9)
    cen, area = triangle_centroids_areas(x[[[0, 1, 2]]])
    can = np.array([0, 0, 0, 1, 1], dtype=bool)
    q = np.zeros(5)
    dep = deposit_vertices(np.array([[-1, 1, 2]]), cen, area, np.array([1e9]), x, m, can, q,
                           min_reach=a, follow=np.array([0.0, 0.0, -1.0]))
    assert dep.n_followed == 1 and dep.lost_W == 0.0
    assert np.isclose(q[3] * m[3], 1e9 * area[0], rtol=1e-14) and q[4] == 0.0
    assert np.isclose(dep.follow_distance_m, 3 * a)
    q[:] = 1.0
    dep = deposit_vertices(np.array([[-1, 1, 2]]), cen, area, np.array([1e9]), x, m, can, q)
    assert np.all(q == 0.0) and dep.n_unreached == 1 and np.isclose(dep.lost_W, 1e9 * area[0])


def test_bad_vertex_rows():
    x = np.zeros((3, 3))
    with pytest.raises(ValueError, match="vertex_rows"):
        deposit_vertices(np.array([[0, 1, 3]]), np.zeros((1, 3)), np.ones(1), np.ones(1), x,
                         np.ones(3), np.ones(3, dtype=bool), np.zeros(3))


def test_delaunay_vertex_index_is_exact():
    from sph_server.surface.surface_reconstruction import reconstruct_delaunay

    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 1e-3, (200, 3))
    pts[50] = pts[49] * [1, 1, 0.5]                       # an (x, y) duplicate, lower: dropped
    T = rng.uniform(300, 3000, 200)
    tri, tT, vidx = reconstruct_delaunay(pts, T, return_index=True)
    tri0, tT0 = reconstruct_delaunay(pts, T)
    assert np.array_equal(tri, tri0) and np.array_equal(tT, tT0)
    assert np.array_equal(tri, pts[vidx]) and 50 not in vidx


def test_scene_refuses_vertices_with_marching_cubes():
    from sph_server.base.scene import SceneError, scene_from_dict
    from sph_server.base.toml_files import read_toml

    doc = read_toml(DATA / "tiny_spot_weld.toml", SceneError, "scene")
    doc["coupling"].update(deposit="vertices", reconstruction="marching_cubes")
    with pytest.raises(SceneError, match="deposit.*delaunay"):
        scene_from_dict(doc, "tiny")
    doc["coupling"].update(deposit="nodes", reconstruction="delaunay")
    with pytest.raises(SceneError, match="coupling.deposit' must be 'sources' or 'vertices'"):
        scene_from_dict(doc, "tiny")


def _run(tmp_path, name, n_rays, deposit="vertices", seed=7):
    from sph_server.base.scene import SceneError, scene_from_dict
    from sph_server.base.toml_files import read_toml
    from sph_server.run.runner import CoupledRun

    doc = read_toml(DATA / f"{name}.toml", SceneError, "scene")
    doc["coupling"]["deposit"] = deposit
    doc["laser"].update(n_rays=n_rays, seed=seed)
    return CoupledRun(scene_from_dict(doc, name), tmp_path / name)


def _absorptance_normal_300K():
    from raytracer_client.optics import OpticsTable

    opt = OpticsTable.builtin("iron")
    n, k = (np.interp(300.0, opt.temperature_K, opt.n), np.interp(300.0, opt.temperature_K, opt.k))
    return 1.0 - ((n - 1) ** 2 + k ** 2) / ((n + 1) ** 2 + k ** 2)


def _gaussian_over_triangles(tri, P, w, n_sub=12):
    """∫ over each triangle (m, 3, 3) of I(r) = 2P/(πw²) exp(−2r²/w²), W: the midpoint rule on
    n_sub² similar sub-triangles (error ~ (dx / (n_sub w))², below 1e-4 here)."""
    i, j = np.meshgrid(np.arange(n_sub), np.arange(n_sub), indexing="ij")
    up = (i + j) <= n_sub - 1
    down = (i + j) <= n_sub - 2
    bary = np.concatenate([np.stack([(i[up] + 1 / 3), (j[up] + 1 / 3)], axis=1),
                           np.stack([(i[down] + 2 / 3), (j[down] + 2 / 3)], axis=1)]) / n_sub
    xy = (tri[:, None, 0, :2] + bary[None, :, :1] * (tri[:, None, 1, :2] - tri[:, None, 0, :2])
          + bary[None, :, 1:] * (tri[:, None, 2, :2] - tri[:, None, 0, :2]))
    I = 2 * P / (np.pi * w * w) * np.exp(-2 * np.sum(xy ** 2, axis=2) / (w * w))
    _, area = triangle_centroids_areas(tri)
    return I.mean(axis=1) * area


def test_flat_plate_each_particle_gets_its_share_of_the_gaussian(tmp_path):
    from tests.direct_exchange import DirectExchange

    n_rays = 200_000
    run = _run(tmp_path, "tiny_spot_weld", n_rays)
    run._begin_window(DirectExchange(run), 0.0)
    tri, _, _ = run.surface(0.0)
    v_rows = run.beam_surface.vertices[0]
    p = run.sim.particles
    assert np.array_equal(tri, p.x[v_rows])               # the mesh goes through the particles
    laser = run.scene.sections["laser"]
    P, w = laser.power_W, 0.5 * laser.spot_diameter_m
    A = _absorptance_normal_300K()
    per_tri = A * _gaussian_over_triangles(tri, P, w)      # W absorbed on each triangle, exact
    ref = np.zeros(p.n)
    np.add.at(ref, v_rows.ravel(), np.repeat(per_tri / 3, 3))
    # Monte-Carlo variance: each ray carries A P / N; triangle t receives Poisson(N P_t / (A P))
    # rays, a vertex a third of each of its triangles' count
    var = np.zeros(p.n)
    np.add.at(var, v_rows.ravel(), np.repeat((A * P / n_rays) ** 2 * (per_tri / (A * P / n_rays)) / 9, 3))
    got = p.q_source * p.m
    on = np.unique(v_rows)
    assert np.all(got[np.setdiff1d(np.arange(p.n), on)] == 0.0)
    assert np.isclose(got.sum(), per_tri.sum(), rtol=5 * np.sqrt(var.sum()) / per_tri.sum())
    z = (got[on] - ref[on]) / np.sqrt(var[on])
    bright = ref[on] > 0.2 * ref.max()                     # enough rays for a normal error
    assert bright.sum() > 20
    assert np.max(np.abs(z[bright])) < 5.0, np.max(np.abs(z[bright]))
    assert 0.4 < np.mean(z[bright] ** 2) < 2.0, np.mean(z[bright] ** 2)


def test_quarter_deposits_what_it_absorbs_and_follows_permutes(tmp_path):
    from tests.direct_exchange import DirectExchange

    run = _run(tmp_path, "tiny_spot_weld_quarter", 20_000)
    rec = run._begin_window(DirectExchange(run), 0.0)
    assert np.isclose(rec["deposited_W"], rec["absorbed_W"], rtol=1e-6)
    sim, heat = run.sim, run.heating
    rows0 = heat.vertices[0].copy()
    # delete one vertex particle: the window's re-deposit keeps the power (its share moves to
    # the other vertices of its triangles) and the vertex map follows the new rows
    victim = int(rows0[np.argmax(sim.particles.q_source[rows0].max(axis=1))][0])
    x_before = sim.particles.x[rows0[rows0 != victim]].copy()
    W_before = float(np.dot(sim.particles.m, sim.particles.q_source))
    gone = np.zeros(sim.particles.n, dtype=bool)
    gone[victim] = True
    sim.delete_particles(gone)
    rows1 = heat.vertices[0]
    assert np.all((rows1 == -1) == (rows0 == victim))
    assert np.array_equal(sim.particles.x[rows1[rows1 >= 0]], x_before)
    q = np.zeros(sim.particles.n)
    dep = heat._deposit(sim, *heat.sources, q)
    assert dep.lost_W == 0.0
    assert np.isclose(heat.full_factor * np.dot(sim.particles.m, q), heat.full_factor * W_before,
                      rtol=1e-12)
