"""Surface reconstruction (paper §4.3 Delaunay, and marching cubes of the colour function)
against shapes with exact area and volume: flat plate, paraboloid crater, bottle-shaped
keyhole with an undercut. Particles fill the shape on a lattice of spacing DX (each one
standing for a cube DX**3), so the exact boundary of the particles' volume is the shape.
"""

import math

import numpy as np
import pytest

from sph_server.surface.surface_detection import detect_surface
from sph_server.base.kernels import CUBIC_SPLINE, WENDLAND_C2, kernel_sigma, kernel_w
from sph_server.surface.surface_reconstruction import (colour_on_grid, reconstruct_delaunay,
                                               reconstruct_marching_cubes, shepard_at_points)

from .particle_sets import csr_neighbours, lattice

DX = 1.0e-5
L = 40 * DX
H = 28 * DX
CX = CY = L / 2
ROI_LO = np.array([4 * DX, 4 * DX, 2 * DX])
ROI_HI = np.array([L - 4 * DX, L - 4 * DX, H + 3 * DX])
ROI_AREA = (L - 8 * DX) ** 2

R_P, D_P = 14 * DX, 10 * DX           # paraboloid crater radius and depth
R_N, R_B, Z_B = 4 * DX, 8 * DX, H - 13 * DX   # bottle: neck radius, bulb radius, bulb centre


def mesh_area(triangles):
    """Total area of triangles (m, 3, 3) in m²."""
    t = np.asarray(triangles, dtype=np.float64)
    return 0.5 * float(np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum())


def cavity_volume_below(triangles, z0):
    """Volume between the plane z = z0 and a surface below it, ∫_S (z0 − z) n_z dA (Gauss):
    the flux of F = (0, 0, z − z0) through the cavity's closed boundary (S, the plane z0 where
    F = 0, vertical ROI walls where n_z = 0), undercuts included, for normals out of the
    material; exact for planar triangles. m³."""
    t = np.asarray(triangles, dtype=np.float64)
    n = 0.5 * np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])   # area-weighted normal
    return float(np.sum((z0 - t[:, :, 2].mean(axis=1)) * n[:, 2]))


def flat_in(p):
    return p[:, 2] < H


def parab_in(p):
    r2 = (p[:, 0] - CX) ** 2 + (p[:, 1] - CY) ** 2
    return p[:, 2] < np.where(r2 < R_P ** 2, H - D_P * (1 - r2 / R_P ** 2), H)


def bottle_in(p):
    r = np.hypot(p[:, 0] - CX, p[:, 1] - CY)
    neck = (r < R_N) & (p[:, 2] > Z_B)
    bulb = np.linalg.norm(p - [CX, CY, Z_B], axis=1) < R_B
    return (p[:, 2] < H) & ~neck & ~bulb


def exact_parab():
    a = D_P / R_P ** 2
    lateral = math.pi / (6 * a * a) * ((1 + 4 * a * a * R_P ** 2) ** 1.5 - 1)
    return lateral + ROI_AREA - math.pi * R_P ** 2, math.pi * R_P ** 2 * D_P / 2


def exact_bottle():
    zs = math.sqrt(R_B ** 2 - R_N ** 2)        # neck meets the sphere zs above its centre
    cap = R_B - zs                             # height of the sphere cap inside the neck
    neck_len = H - Z_B - zs
    volume = (4 / 3 * math.pi * R_B ** 3 + math.pi * R_N ** 2 * neck_len
              - math.pi * cap ** 2 * (3 * R_B - cap) / 3)
    area = (4 * math.pi * R_B ** 2 - 2 * math.pi * R_B * cap + 2 * math.pi * R_N * neck_len
            + ROI_AREA - math.pi * R_N ** 2)
    return area, volume


SHAPES = {"flat": (flat_in, (ROI_AREA, 0.0)), "paraboloid": (parab_in, exact_parab()),
          "bottle": (bottle_in, exact_bottle())}


def particles(shape):
    x = lattice([0, 0, 0], [L, L, H], DX)
    return x[SHAPES[shape][0](x)]


def surface_points(x):
    s, idx = csr_neighbours(x, 2 * DX)
    cand = np.all((x > ROI_LO) & (x < ROI_HI), axis=1)
    surf, _ = detect_surface(x, s, idx, 2 * DX, math.radians(60), cand)
    return x[surf]


def temperature(x):
    return 300.0 + 2e8 * (x[..., 2] - H) + 1e8 * x[..., 0]   # K, linear


@pytest.fixture(scope="module", params=sorted(SHAPES))
def shape_case(request):
    x = particles(request.param)
    return request.param, x, surface_points(x)


@pytest.mark.validation
def test_marching_cubes_area_volume(shape_case):
    name, x, _ = shape_case
    area_ex, vol_ex = SHAPES[name][1]
    tri, tv = reconstruct_marching_cubes(x, np.full(len(x), DX ** 3), temperature(x),
                                         1.2 * DX, DX / 2, ROI_LO, ROI_HI)
    area = mesh_area(tri)
    vol = cavity_volume_below(tri, H)
    # measured: flat 1.0000 / paraboloid 0.992 / bottle 0.993 area ratio;
    # volume ratio paraboloid 0.998, bottle 1.002
    assert abs(area / area_ex - 1) < 0.02, (name, area / area_ex)
    if vol_ex > 0:
        assert abs(vol / vol_ex - 1) < 0.02, (name, vol / vol_ex)
    else:
        assert abs(vol) < 1e-3 * ROI_AREA * DX
    # all normals out of the material: flat part faces +z, and the volume is positive
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    cen = tri.mean(axis=1)
    far = np.hypot(cen[:, 0] - CX, cen[:, 1] - CY) > R_P + 2 * DX
    assert np.all(n[far, 2] > 0)
    # Shepard temperature: biased inwards by about |grad T| * dx at most
    grad = math.hypot(2e8, 1e8)
    assert np.max(np.abs(tv - temperature(cen))) < 1.5 * grad * DX


@pytest.mark.validation
def test_delaunay_area_volume_and_undercut_failure(shape_case):
    name, x, pts = shape_case
    area_ex, vol_ex = SHAPES[name][1]
    tri, tv = reconstruct_delaunay(pts, temperature(pts))
    # vertex temperatures are linear -> the vertex mean is the centroid value exactly
    np.testing.assert_allclose(tv, temperature(tri.mean(axis=1)), rtol=1e-12)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(n[:, 2] > 0)
    z_top = H - DX / 2        # vertices are particle centres, dx/2 under the boundary
    area = mesh_area(tri)
    vol = cavity_volume_below(tri, z_top)
    if name == "bottle":
        # the paper's method cannot represent the undercut: measured V ratio 0.44, A 0.81
        assert vol / vol_ex < 0.6, vol / vol_ex
        assert area / area_ex < 0.9, area / area_ex
    else:
        # the mesh spans the hull of the surface particle centres, dx/2 short of the ROI
        # per side; lattice stair steps on the crater wall add zigzag area (measured +4.1 %)
        area_hull = area_ex - (ROI_AREA - (L - 9 * DX) ** 2)
        tol = 1e-9 if name == "flat" else 0.06
        assert abs(area / area_hull - 1) < tol, (name, area / area_hull)
        if vol_ex > 0:   # measured 0.998
            assert abs(vol / vol_ex - 1) < 0.03, vol / vol_ex
        else:
            assert abs(vol) < 1e-9 * ROI_AREA * DX


def test_marching_cubes_keeps_undercut_geometry():
    """The bottle's bulb is wider than its neck: the mesh has points under the overhang,
    at radius > neck radius and depth below the neck, that a graph z(x, y) cannot have."""
    x = particles("bottle")
    tri, _ = reconstruct_marching_cubes(x, np.full(len(x), DX ** 3), np.zeros(len(x)), 1.2 * DX,
                                        DX / 2, ROI_LO, ROI_HI)
    v = tri.reshape(-1, 3)
    r = np.hypot(v[:, 0] - CX, v[:, 1] - CY)
    widest = r[v[:, 2] < H - 2 * DX].max()
    assert abs(widest - R_B) < 0.5 * DX, widest / DX
    # deepest point: bottom of the bulb
    assert abs(v[:, 2].min() - (Z_B - R_B)) < 0.5 * DX


@pytest.mark.parametrize("dim", [2, 3])
def test_colour_kernel_partition_of_unity_and_py_func(dim):
    """c = 1 deep inside a filled lattice (kernel normalisation), numba == py_func.
    The lattice sum of M4 differs from 1 by 0.43 % (3D) at h = 1.3 dx, 1e-4 at h = 2 dx."""
    x = lattice([0] * dim, [14 * DX] * dim, DX)
    origin = np.full(dim, 6 * DX)
    shape = np.full(dim, 3, dtype=np.int64)
    for hfac, tol in ((1.3, 6e-3), (2.0, 2e-4)):
        c = np.empty(3 ** dim)
        colour_on_grid(x, np.full(len(x), DX ** dim), hfac * DX, origin, DX / 2, shape, c)
        np.testing.assert_allclose(c, 1.0, atol=tol)
    c2 = np.empty(3 ** dim)
    colour_on_grid.py_func(x, np.full(len(x), DX ** dim), 2.0 * DX, origin, DX / 2, shape, c2)
    np.testing.assert_allclose(c, c2, rtol=1e-12)


@pytest.mark.parametrize("kernel", [CUBIC_SPLINE, WENDLAND_C2], ids=["cubic_spline", "wendland_c2"])
def test_colour_and_shepard_use_the_solvers_kernel(kernel):
    """The colour function (1) and the Shepard values (2) are sums of the solver's kernel
    (sph_server.base.kernels, ``sim.kernel``), checked against the sum written out per node."""
    rng = np.random.default_rng(3)
    x = rng.uniform(0.0, 6 * DX, size=(200, 3))
    vol = rng.uniform(0.5, 1.5, size=200) * DX ** 3
    h = 1.3 * DX
    origin = np.full(3, 2 * DX)
    shape = np.array([3, 4, 5], dtype=np.int64)
    c = np.empty(int(np.prod(shape)))
    colour_on_grid(x, vol, h, origin, DX / 2, shape, c, kernel)
    nodes = origin + DX / 2 * np.stack(np.meshgrid(*[np.arange(k) for k in shape], indexing="ij"),
                                       axis=-1).reshape(-1, 3)
    w_norm = kernel_sigma(h, 3, kernel)
    W = np.array([[kernel_w(r, h, w_norm, kernel) for r in row]
                  for row in np.linalg.norm(nodes[:, None, :] - x[None, :, :], axis=2)])
    np.testing.assert_allclose(c, W @ vol, rtol=1e-12, atol=1e-15)
    values = rng.uniform(300.0, 3000.0, size=200)
    T = shepard_at_points(nodes, x, vol, values, h, kernel)
    np.testing.assert_allclose(T, (W * vol) @ values / (W @ vol), rtol=1e-12)


def test_empty_and_bad_input():
    x = particles("flat")
    above = np.array([0, 0, 10 * DX]) + ROI_LO
    tri, tv = reconstruct_marching_cubes(x, np.full(len(x), DX ** 3), np.zeros(len(x)),
                                         1.2 * DX, DX / 2, ROI_LO + [0, 0, H], ROI_HI + above)
    assert tri.shape == (0, 3, 3) and tv.shape == (0,)
    with pytest.raises(ValueError, match="at least 3"):
        reconstruct_delaunay(np.zeros((5, 3)), np.zeros(5))
    with pytest.raises(ValueError, match="roi"):
        reconstruct_marching_cubes(x, np.ones(len(x)), np.zeros(len(x)), DX, DX, ROI_HI, ROI_LO)
    with pytest.raises(ValueError, match="values"):
        reconstruct_delaunay(x, np.zeros(3))
