"""Beam sampling against the analytic profiles and the Gaussian-beam caustic."""

import numpy as np
import pytest

from raytracer_client.beam import Beam, uniform_samples


def radial(beam, o):
    """Distance of points o (n, 3) from the beam axis."""
    d = np.array(beam.direction)
    rel = o - np.array(beam.position)
    return np.linalg.norm(rel - np.outer(rel @ d, d), axis=1)


@pytest.mark.validation
@pytest.mark.parametrize("sampling", ["random", "sobol"])
def test_gaussian_profile_moments(sampling):
    w = 1e-4
    beam = Beam(1.0, 2 * w)
    o, d = beam.sample(100_000, seed=3, sampling=sampling)
    r = radial(beam, o)
    # P(r < w) = 1 - e^-2 for I ~ exp(-2 r^2 / w^2); binomial sigma ~ 1.1e-3
    assert np.mean(r < w) == pytest.approx(1 - np.exp(-2), abs=5e-3)
    # <r^2> = w^2 / 2
    assert np.mean(r**2) == pytest.approx(w * w / 2, rel=1.5e-2)
    np.testing.assert_allclose(d, np.tile([0, 0, -1.0], (len(d), 1)))


@pytest.mark.validation
def test_tophat_profile():
    beam = Beam(1.0, 3e-4, profile="tophat", direction=(1.0, 1.0, -2.0), position=(1e-3, 0, 0))
    o, d = beam.sample(50_000, seed=1)
    r = radial(beam, o)
    R = 1.5e-4
    assert r.max() <= R * (1 + 1e-12)
    assert np.mean(r**2) == pytest.approx(R * R / 2, rel=1.5e-2)  # uniform disk
    assert np.mean(r < R / 2) == pytest.approx(0.25, abs=6e-3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    # origins lie in the plane across the axis through `position` (start_offset = 0)
    np.testing.assert_allclose((o - beam.position) @ np.array(beam.direction), 0.0, atol=1e-15)


@pytest.mark.validation
@pytest.mark.parametrize("profile", ["gaussian", "tophat"])
def test_focused_beam_follows_caustic(profile):
    w0, lam, m2, z0 = 50e-6, 1.064e-6, 3.0, -1e-3
    beam = Beam(1.0, 2 * w0, profile=profile, waist_z=z0, m2=m2, wavelength_m=lam)
    zr = np.pi * w0**2 / (m2 * lam)
    assert beam.rayleigh_length_m == pytest.approx(zr)
    o, d = beam.sample(40_000, seed=2, start_offset=-3e-3)  # start plane at z = +3 mm
    np.testing.assert_allclose(o[:, 2], 3e-3)
    r0_sq = None
    for z in (z0, z0 - 2 * zr, z0 + zr, z0 + 3 * zr):
        t = (z - o[:, 2]) / d[:, 2]
        p = o + t[:, None] * d
        ms = np.mean(np.sum(p[:, :2] ** 2, axis=1))
        w_z = w0 * np.sqrt(1 + ((z - z0) / zr) ** 2)
        assert beam.radius_at(z) == pytest.approx(w_z)
        # mean square radius: w^2/2 for both profiles (tophat: R^2/2)
        assert ms == pytest.approx(w_z**2 / 2, rel=2e-2)
        if z == z0:
            r0_sq = np.sum(p[:, :2] ** 2, axis=1)
        else:  # every ray scales by w(z)/w0: the profile keeps its shape
            r_sq = np.sum(p[:, :2] ** 2, axis=1)
            np.testing.assert_allclose(r_sq, r0_sq * (w_z / w0) ** 2, rtol=1e-8, atol=1e-20)
    # far-field half-angle divergence: tan(angle) = rho / zR
    tan = np.linalg.norm(d[:, :2], axis=1) / -d[:, 2]
    np.testing.assert_allclose(tan, np.sqrt(r0_sq) / zr, rtol=1e-8, atol=1e-14)


def test_seeds_and_start_plane():
    a = uniform_samples(1000, seed=5)
    assert np.array_equal(a, uniform_samples(1000, seed=5))
    assert not np.array_equal(a, uniform_samples(1000, seed=6))
    s = uniform_samples(1024, seed=5, sampling="sobol")
    assert np.array_equal(s, uniform_samples(1024, seed=5, sampling="sobol"))
    assert not np.array_equal(s, uniform_samples(1024, seed=6, sampling="sobol"))
    assert s.min() >= 0 and s.max() < 1
    beam = Beam(1.0, 1e-4, position=(0, 0, 0))
    tri = np.array([[[0, 0, 1e-3], [1e-3, 0, 2e-3], [0, 1e-3, -1e-3]]])
    s0 = beam.start_offset_before(tri)
    assert s0 < -2e-3  # the plane lies above the highest vertex (z = 2 mm)


@pytest.mark.parametrize("kwargs,match", [
    (dict(power_W=-1, spot_diameter_m=1e-4), "power_W"),
    (dict(power_W=1, spot_diameter_m=0), "spot_diameter_m"),
    (dict(power_W=1, spot_diameter_m=1e-4, profile="donut"), "profile"),
    (dict(power_W=1, spot_diameter_m=1e-4, direction=(0, 0, 0)), "direction"),
    (dict(power_W=1, spot_diameter_m=1e-4, m2=0.5), "m2"),
    (dict(power_W=1, spot_diameter_m=1e-4, position=(0, np.nan, 0)), "position"),
])
def test_beam_rejects_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Beam(**kwargs)
