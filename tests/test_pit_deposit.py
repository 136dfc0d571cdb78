"""benchmarks/pit_deposit.py on the flat quarter plate at dx = 50 µm with few rays.

Independent reference: on a flat plate at 300 K every ray hits once at normal incidence and
reflects straight up out of the scene, so the absorbed power is A(300 K, 0°) × P, with A from
the iron optics table (``raytracer_client.optics.OpticsTable``, Fresnel at normal incidence),
up to the rays of the Gaussian beam's tail that fall beyond the reconstructed surface
(r > region radius 0.45 mm = 3 spot radii: a fraction exp(−2·9) ~ 1.5e-8). The Monte-Carlo
error of the total is zero in that limit (every ray carries P/N and is absorbed with the same
A), so the tolerance is 1e-3 (the float32 intensities), and the deposit must hand all of it to
the particles (the full body's Σ q m)."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from pit_deposit import column_stats, inside_paraboloid, paraboloid_mesh, run_case  # noqa: E402


def _absorptance_normal_300K():
    from raytracer_client.optics import OpticsTable

    opt = OpticsTable.builtin("iron")
    n, k = (np.interp(300.0, opt.temperature_K, opt.n), np.interp(300.0, opt.temperature_K, opt.k))
    return 1.0 - ((n - 1) ** 2 + k ** 2) / ((n + 1) ** 2 + k ** 2)


def test_flat_plate_absorbs_A_times_P(tmp_path):
    rows, run = run_case(50e-6, 0.0, 150e-6, [1, 2], tmp_path, n_rays=2000)
    A = _absorptance_normal_300K()
    assert 0.2 < A < 0.6
    for r in rows:
        assert r["incident_W"] == pytest.approx(3000.0, rel=1e-9)
        assert r["absorbed_W"] == pytest.approx(A * 3000.0, rel=1e-3)
        assert r["deposited_W"] == pytest.approx(r["absorbed_W"], rel=1e-3)
        assert r["refl_per_ray"] == pytest.approx(0.0, abs=1e-9)
        # the bottom particle of the flat plate is a top-layer particle at z0
        assert r["z_bot_m"] == pytest.approx(r["z0_m"])
    # two seeds: different rays, so the bottom particle's power differs (the check sees seeds)
    assert rows[0]["P_bot_Wm2"] != rows[1]["P_bot_Wm2"]
    # Gaussian peak 2P/(π w²) with w = 150 µm, times A, near the axis: within 30 % at 2000 rays
    peak = A * 2 * 3000.0 / (np.pi * (150e-6) ** 2)
    assert np.mean([r["col_half_Wm2"] for r in rows]) == pytest.approx(peak, rel=0.3)


def test_cavity_mask_and_mesh():
    x = np.array([[0.0, 0.0, -1e-6], [0.0, 0.0, -200e-6], [140e-6, 0.0, -5e-6], [160e-6, 0, 0]])
    got = inside_paraboloid(x, 0.0, 150e-6, 150e-6)
    assert got.tolist() == [True, False, True, False]
    tri = paraboloid_mesh(0.0, 150e-6, 150e-6, 450e-6)
    # projected area of the mesh = the disc of r_out (polygon of 192 sectors)
    e1, e2 = tri[:, 1, :2] - tri[:, 0, :2], tri[:, 2, :2] - tri[:, 0, :2]
    proj = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    assert proj == pytest.approx(np.pi * (450e-6) ** 2, rel=1e-3)
    assert tri[:, :, 2].min() == pytest.approx(-150e-6)
