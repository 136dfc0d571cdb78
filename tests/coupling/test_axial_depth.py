"""Keyhole depth along the beam axis (sph_server.surface.keyhole_measures.axial_depth)."""

import numpy as np

from sph_server.surface.keyhole_measures import axial_depth, keyhole_depth


def _crater(depth, radius=4e-4, n=30, z0=0.0):
    g = np.linspace(-2 * radius, 2 * radius, n)
    X, Y = np.meshgrid(g, g)
    R2 = (X**2 + Y**2) / radius**2
    Z = z0 - np.where(R2 < 1, depth * (1 - R2), 0.0)
    tris = []
    for i in range(n - 1):
        for j in range(n - 1):
            p = lambda a, b: (X[a, b], Y[a, b], Z[a, b])
            tris += [[p(i, j), p(i + 1, j), p(i + 1, j + 1)], [p(i, j), p(i + 1, j + 1), p(i, j + 1)]]
    return np.array(tris)


def test_axial_depth_of_a_paraboloid_is_its_depth():
    tri = _crater(2e-4)
    # n even: the axis point (0,0) is a grid vertex only for odd n; either way the exact depth
    # at the axis is interpolated linearly on the containing triangle
    d = axial_depth(tri, 0.0, (0.0, 0.0), 1e-5)
    assert abs(d - 2e-4) < 2e-4 * 0.01


def test_stray_particles_and_droplets_do_not_fool_it():
    tri = _crater(1e-4)
    stray = np.array([[[3e-4, 3e-4, -9e-4], [3.1e-4, 3e-4, -9e-4], [3e-4, 3.1e-4, -9e-4]]])
    droplet = np.array([[[-1e-5, -1e-5, 5e-4], [1e-5, -1e-5, 5e-4], [0.0, 2e-5, 5e-4]]])
    mesh = np.concatenate([tri, stray, droplet])
    assert abs(axial_depth(mesh, 0.0, (0.0, 0.0), 2e-5, probe_radius=1e-5) - 1e-4) < 2e-6
    # the lowest-vertex rule does take the stray particle: that is why the runner uses the axis
    assert keyhole_depth(mesh.reshape(-1, 3), 0.0, np.zeros(2), 5e-4) > 8e-4


def test_no_hit_gives_zero_and_empty_mesh():
    assert axial_depth(np.zeros((0, 3, 3)), 0.0, (0.0, 0.0), 1e-5) == 0.0
    tri = _crater(1e-4) + np.array([5e-3, 0.0, 0.0])
    assert axial_depth(tri, 0.0, (0.0, 0.0), 1e-5) == 0.0


def test_runner_height_field_drops_particles_with_matter_above():
    from sph_server.run.runner import _visible_from_above

    dx = 1.0
    # a column of 3 particles and a lone one beside it; the lone one and the column's top are
    # visible, the two below the top are not
    x = np.array([[0, 0, 0], [0, 0, 1], [0, 0, 2], [3, 0, 0.0]])
    start = np.array([0, 2, 4, 6, 6], dtype=np.int64)
    nbr = np.array([1, 2, 0, 2, 0, 1], dtype=np.int32)
    out = np.zeros(4, dtype=np.bool_)
    _visible_from_above(x, np.arange(4), start, nbr, 0.5 * dx, 0.5 * dx, out)
    assert out.tolist() == [False, False, True, True]
