"""Small analytic meshes for the ray-tracer tests (triangles (n, 3, 3) float64, m)."""

import numpy as np


def plate(half_x, half_y, nx=1, ny=1, z=0.0):
    """Flat rectangle [−half_x, half_x] × [−half_y, half_y] at height z, 2·nx·ny triangles."""
    xs = np.linspace(-half_x, half_x, nx + 1)
    ys = np.linspace(-half_y, half_y, ny + 1)
    tris = []
    for i in range(nx):
        for j in range(ny):
            a = (xs[i], ys[j], z)
            b = (xs[i + 1], ys[j], z)
            c = (xs[i + 1], ys[j + 1], z)
            d = (xs[i], ys[j + 1], z)
            tris.append((a, b, c))
            tris.append((a, c, d))
    return np.array(tris, dtype=np.float64)


def rotate_x(tri, angle_rad):
    """Rotate triangles about the x axis by angle_rad."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    return tri @ rot.T


def v_groove(half_angle_rad, depth, half_length, n_along=1):
    """2-D V-groove along y: apex on the y axis at z=0, walls at ±half_angle from the +z axis,
    opening at z = depth (half-width depth·tan α). Two walls of 2·n_along triangles each."""
    x_top = depth * np.tan(half_angle_rad)
    ys = np.linspace(-half_length, half_length, n_along + 1)
    tris = []
    for sgn in (-1.0, 1.0):
        for j in range(n_along):
            a = (0.0, ys[j], 0.0)
            b = (0.0, ys[j + 1], 0.0)
            c = (sgn * x_top, ys[j + 1], depth)
            d = (sgn * x_top, ys[j], depth)
            tris.append((a, b, c))
            tris.append((a, c, d))
    return np.array(tris, dtype=np.float64)


def cone_cavity(radius, depth, n_theta=32, n_z=8, rim=None):
    """Conical keyhole opening upward: apex at (0, 0, −depth), rim circle of ``radius`` at z=0,
    optionally a flat annulus out to ``rim``."""
    th = np.linspace(0.0, 2.0 * np.pi, n_theta + 1)
    zs = np.linspace(-depth, 0.0, n_z + 1)
    rs = radius * (zs + depth) / depth
    tris = []
    for k in range(n_z):
        for i in range(n_theta):
            p = lambda r, t, z: (r * np.cos(t), r * np.sin(t), z)
            a, b = p(rs[k], th[i], zs[k]), p(rs[k], th[i + 1], zs[k])
            c, d = p(rs[k + 1], th[i + 1], zs[k + 1]), p(rs[k + 1], th[i], zs[k + 1])
            if k > 0:
                tris.append((a, b, c))
            tris.append((a, c, d))
    if rim is not None:
        for i in range(n_theta):
            p = lambda r, t: (r * np.cos(t), r * np.sin(t), 0.0)
            a, b = p(radius, th[i]), p(radius, th[i + 1])
            c, d = p(rim, th[i + 1]), p(rim, th[i])
            tris.append((a, b, c))
            tris.append((a, c, d))
    return np.array(tris, dtype=np.float64)
