"""The tracer against analytic references: plates, V-groove, integrating sphere, Gaussian map."""

import numpy as np
import pytest
import trimesh
from scipy.special import erf

from raytracer_client.beam import Beam
from raytracer_client.optics import ConstantAbsorptivity, OpticsTable
from raytracer_client.tracer import trace
from .raytracer_meshes import plate, rotate_x, v_groove
from .test_optics import born_wolf_absorptance

FE = OpticsTable.builtin("iron")
AL = OpticsTable.builtin("aluminium")


@pytest.mark.validation
@pytest.mark.parametrize("table,T", [(FE, 300.0), (AL, 300.0), (FE, 2500.0)])
@pytest.mark.parametrize("deg", [0.0, 30.0, 60.0, 80.0])
def test_tilted_plate_equals_fresnel(table, T, deg):
    w = 1e-4
    th = np.radians(deg)
    tri = rotate_x(plate(20 * w, 20 * w / np.cos(th), 3, 3), th)
    beam = Beam(250.0, 2 * w)
    res = trace(tri, np.full(len(tri), T), beam, table, n_rays=20_000, seed=1)
    N = table.complex_index(T)
    a_s, a_p = born_wolf_absorptance(N.real, N.imag, th if deg else 1e-12)
    # every ray meets the plate once at the same angle: no Monte-Carlo variance
    assert res.absorptance == pytest.approx(0.5 * (a_s + a_p), rel=1e-9)
    assert res.escaped_W == pytest.approx(250.0 * (1 - res.absorptance), rel=1e-9)
    assert res.n_hits == 20_000 and res.n_self_hits == 0 and res.lost_W == 0.0
    assert res.balance_residual < 1e-9


@pytest.mark.validation
@pytest.mark.parametrize("pol", ["s", "p"])
def test_tilted_plate_s_and_p(pol):
    th = np.radians(70.0)
    tri = rotate_x(plate(1e-2, 1e-2 / np.cos(th)), th)
    table = OpticsTable.builtin("iron", polarisation=pol)
    res = trace(tri, 300.0, Beam(1.0, 1e-3), table, n_rays=2000)
    a_s, a_p = born_wolf_absorptance(2.96, 4.00, th)
    assert res.absorptance == pytest.approx(a_s if pol == "s" else a_p, rel=1e-9)


@pytest.mark.validation
def test_lambert_plate_absorbs_constant_and_reflections_leave():
    tri = rotate_x(plate(1e-2, 1e-2, 4, 4), np.radians(25.0))
    res = trace(tri, 300.0, Beam(10.0, 2e-3), ConstantAbsorptivity(0.35), n_rays=20_000,
                reflection="lambert", seed=4)
    assert res.absorptance == pytest.approx(0.35, rel=1e-12)
    assert res.n_hits == 20_000 and res.n_self_hits == 0  # diffuse rays leave a flat plate
    assert res.escaped_W == pytest.approx(6.5, rel=1e-12)


def groove_reference(N, alpha, n_refl):
    """A_tot = 1 − Π_j R(θ_j), θ_j = |90° − (2j − 1)α| (physics_data.md §4a), j = 1..n_refl."""
    refl = 1.0
    for j in range(1, n_refl + 1):
        th = abs(np.pi / 2 - (2 * j - 1) * alpha)
        a_s, a_p = born_wolf_absorptance(N.real, N.imag, max(th, 1e-12))
        refl *= 1 - 0.5 * (a_s + a_p)
    return 1 - refl


@pytest.mark.validation
@pytest.mark.parametrize("n_walls", [3, 10])
def test_v_groove_reflection_sequence(n_walls):
    # half-angle 90°/n: every ray parallel to the axis makes exactly n reflections (the
    # unfolded groove is a regular 2n-gon, entered and left through opposite sides)
    alpha = np.pi / 2 / n_walls
    depth = 1e-3
    tri = v_groove(alpha, depth, 5e-3, n_along=4)
    half_open = depth * np.tan(alpha)
    beam = Beam(100.0, 1.6 * half_open, profile="tophat")
    res = trace(tri, 300.0, beam, FE, n_rays=20_000, seed=2)
    ref = groove_reference(FE.complex_index(300.0), alpha, n_walls)
    # rays within float32 resolution of the apex may take another path: allow a few
    assert res.absorptance == pytest.approx(ref, abs=5e-4)
    assert res.n_hits == pytest.approx(n_walls * 20_000, rel=1e-3)
    assert res.n_self_hits == 0
    assert res.balance_residual < 1e-9


@pytest.mark.validation
def test_micrometre_groove_far_from_origin_no_self_hits():
    # a keyhole is micrometres across and may sit centimetres from the origin (seam welding)
    alpha = np.pi / 2 / 10
    depth = 60e-6
    tri = v_groove(alpha, depth, 100e-6, n_along=8) + np.array([0.05, -0.03, 0.002])
    beam = Beam(1.0, 1.6 * depth * np.tan(alpha), profile="tophat", position=(0.05, -0.03, 0.0))
    res = trace(tri, 300.0, beam, FE, n_rays=20_000, seed=5)
    assert res.n_self_hits == 0
    assert res.absorptance == pytest.approx(groove_reference(FE.complex_index(300.0), alpha, 10), abs=1e-3)


def test_self_hit_counter_detects_missing_offset(monkeypatch):
    # without the offset, float32 Embree re-hits the triangle the ray is leaving
    import raytracer_client.tracer as tracer_mod

    monkeypatch.setattr(tracer_mod, "OFFSET_REL", 0.0)
    tri = v_groove(np.pi / 20, 60e-6, 100e-6, n_along=8) + np.array([0.05, -0.03, 0.002])
    beam = Beam(1.0, 1.6 * 60e-6 * np.tan(np.pi / 20), profile="tophat", position=(0.05, -0.03, 0.0))
    res = tracer_mod.trace(tri, 300.0, beam, FE, n_rays=20_000, seed=5)
    assert res.n_self_hits > 0


@pytest.mark.validation
def test_lambert_integrating_sphere():
    # Sphere of Lambert walls with a cap-shaped port of area fraction f: a Lambert emitter on
    # a sphere irradiates the sphere uniformly, so each diffuse bounce leaves with probability
    # f; A_eff = A Σ ((1−A)(1−f))^k = A / (1 − (1−A)(1−f)).
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1e-3)
    tri = np.asarray(sphere.triangles)
    area = np.asarray(sphere.area_faces)
    port = tri[:, :, 2].min(axis=1) > 0.8e-3  # faces entirely above z = 0.8 R
    f = area[port].sum() / area.sum()
    A = 0.3
    beam = Beam(1.0, 0.4e-3, profile="tophat")
    res = trace(tri[~port], 300.0, beam, ConstantAbsorptivity(A), n_rays=200_000,
                reflection="lambert", seed=7, max_reflections=200, min_power_fraction=1e-9)
    ref = A / (1 - (1 - A) * (1 - f))
    # MC sigma ~ 6e-4 (seeds 0-3 at 1e5 rays: |error| <= 1.6e-3); faceting of the 5120-face
    # sphere makes its irradiance slightly non-uniform
    assert 0.07 < f < 0.11
    assert res.absorptance == pytest.approx(ref, abs=3e-3)
    assert res.balance_residual < 1e-9
    assert res.lost_W / res.incident_W < 1e-6


@pytest.mark.validation
def test_gaussian_intensity_map():
    w, P, A = 2e-4, 500.0, 0.4
    tri = plate(1.5 * w, 1.5 * w, 30, 30)
    res = trace(tri, 300.0, Beam(P, 2 * w), ConstantAbsorptivity(A), n_rays=400_000, seed=11)
    centroid = tri.mean(axis=1)
    r2 = np.sum(centroid[:, :2] ** 2, axis=1)
    exact = A * 2 * P / (np.pi * w * w) * np.exp(-2 * r2 / (w * w))
    area = 0.5 * (3 * w / 30) ** 2
    expected_rays = exact * area / (A * P) * 400_000
    sigma = exact / np.sqrt(expected_rays)
    z = (res.intensity - exact) / sigma
    inner = r2 < w * w
    # chi^2 per triangle near 1 (Poisson noise only); a wrong w or profile gives >> 1
    assert 0.8 < np.mean(z[inner] ** 2) < 1.25
    assert abs(np.mean(z[inner])) < 0.2
    # total absorbed: the plate holds erf(1.5 sqrt 2)^2 of the Gaussian's power
    frac = erf(1.5 * np.sqrt(2)) ** 2
    assert res.absorbed_W == pytest.approx(A * P * frac, rel=3e-3)


@pytest.mark.validation
def test_lambert_directions_are_cosine_weighted_on_the_incident_side():
    from raytracer_client.tracer import _bounce_kernel

    m = 200_000
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], dtype=float)
    normal = np.array([[0.0, 0.0, 1.0]])
    for dz, side in ((-1.0, 1.0), (1.0, -1.0)):  # rays from above and from below
        o = np.zeros((m, 3))
        d = np.tile([0.0, 0.0, dz], (m, 1))
        outs = [np.empty((m, 3)), np.empty((m, 3)), np.empty(m), np.empty(m, dtype=np.int64),
                np.empty((m, 3), dtype=np.float32), np.empty((m, 3), dtype=np.float32)]
        rand = np.random.default_rng(0).random((m, 2))
        k = _bounce_kernel(o, d, np.ones(m), np.full(m, -1), np.zeros(m, dtype=np.int32),
                           np.full(m, 0.25), np.full(m, 0.25), np.zeros(1, dtype=np.int64), tri,
                           normal, np.zeros(1, dtype=np.complex128), 0, 0.5, True, rand, 1e-6,
                           0.0, True, np.zeros(3), 1.0, np.empty(m, dtype=np.int64),
                           np.empty(m), np.zeros(6), np.zeros(2, dtype=np.int64), *outs)
        assert k == m
        cos = outs[1][:, 2] * side
        assert cos.min() >= 0.0  # reflected into the half-space the ray came from
        assert np.mean(cos) == pytest.approx(2 / 3, abs=3e-3)  # ∫cos² / ∫cos over hemisphere
        assert np.mean(cos**2) == pytest.approx(1 / 2, abs=3e-3)
        np.testing.assert_allclose(outs[0][:, 2], side * 1e-6)  # offset on the incident side
        assert abs(np.mean(outs[1][:, 0])) < 5e-3 and abs(np.mean(outs[1][:, 1])) < 5e-3


@pytest.mark.validation
def test_focused_beam_on_plate_below_waist():
    # plate one Rayleigh length past the waist: w = √2 w0; a square of half-width w(z) holds
    # erf(√2)² of the power
    w0, m2, lam = 50e-6, 2.0, 1.064e-6
    zr = np.pi * w0**2 / (m2 * lam)
    z_plate = -1e-3
    beam = Beam(10.0, 2 * w0, waist_z=z_plate + zr, m2=m2, wavelength_m=lam)
    wz = beam.radius_at(z_plate)
    assert wz == pytest.approx(np.sqrt(2) * w0)
    res = trace(plate(wz, wz, z=z_plate), 300.0, beam, ConstantAbsorptivity(1.0), n_rays=65536,
                sampling="sobol", seed=3)
    assert res.absorbed_W == pytest.approx(10.0 * erf(np.sqrt(2)) ** 2, rel=2e-3)
    # a collimated beam of the same spot diameter would put erf(2)² on it instead
    assert abs(erf(np.sqrt(2)) ** 2 - erf(2.0) ** 2) > 0.05
