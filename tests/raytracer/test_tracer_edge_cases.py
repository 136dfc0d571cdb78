"""Tracer robustness, determinism, engines, convergence, and the trace command."""

import json

import numpy as np
import pytest
from scipy.special import erf

from raytracer_client.beam import Beam
from raytracer_client.optics import ConstantAbsorptivity, OpticsTable
from raytracer_client.trace_cli import read_stl, trace_command
from raytracer_client.tracer import trace

from .raytracer_meshes import cone_cavity, plate, v_groove

FE = OpticsTable.builtin("iron")


def test_embree_matches_numpy_reference_on_a_cavity():
    tri = cone_cavity(150e-6, 400e-6, 24, 6, rim=400e-6)
    beam = Beam(100.0, 200e-6)
    kw = dict(n_rays=3000, seed=3)
    a = trace(tri, 300.0, beam, FE, engine="embree", **kw)
    b = trace(tri, 300.0, beam, FE, engine="numpy", **kw)
    assert a.n_hits > 3 * 3000  # several reflections per ray
    # float32 vs float64 may change the odd ray near an edge; tallies otherwise equal
    assert abs(a.n_hits - b.n_hits) <= 0.002 * b.n_hits
    assert a.absorbed_W == pytest.approx(b.absorbed_W, rel=2e-3)
    close = np.isclose(a.absorbed_per_triangle, b.absorbed_per_triangle, rtol=1e-6, atol=1e-12)
    assert close.mean() > 0.95
    assert a.n_self_hits == 0 and b.n_self_hits == 0


def test_seed_determinism_and_thread_independence():
    tri = cone_cavity(150e-6, 400e-6, 32, 8, rim=400e-6)
    beam = Beam(100.0, 200e-6)
    for refl in ("specular", "lambert"):
        kw = dict(n_rays=140_000, seed=9, reflection=refl)  # three chunks of rays
        one = trace(tri, 300.0, beam, FE, n_threads=1, **kw)
        two = trace(tri, 300.0, beam, FE, n_threads=2, **kw)
        assert np.array_equal(one.absorbed_per_triangle, two.absorbed_per_triangle)
        assert one.escaped_W == two.escaped_W and one.n_hits == two.n_hits
        other = trace(tri, 300.0, beam, FE, n_threads=2, **{**kw, "seed": 10})
        assert not np.array_equal(one.absorbed_per_triangle, other.absorbed_per_triangle)


def test_degenerate_triangles_get_nothing_and_keep_order():
    base = plate(1e-3, 1e-3, 2, 2)
    degenerate = np.array([
        [[0, 0, 0], [0, 0, 0], [0, 0, 0]],            # a point
        [[-1e-3, 0, 0], [0, 0, 0], [1e-3, 0, 0]],     # collinear
        [[0, 0, 0], [1e-4, 1e-4, 0], [1e-4, 1e-4, 0]],  # repeated vertex
    ], dtype=float)
    tri = np.concatenate([base[:3], degenerate, base[3:]])
    beam = Beam(10.0, 1e-3)
    ref = trace(base, 300.0, beam, FE, n_rays=20_000)
    res = trace(tri, 300.0, beam, FE, n_rays=20_000)
    assert res.n_zero_area == 3 and ref.n_zero_area == 0
    np.testing.assert_array_equal(res.intensity[3:6], 0.0)
    np.testing.assert_array_equal(res.absorbed_per_triangle[3:6], 0.0)
    np.testing.assert_allclose(np.delete(res.intensity, [3, 4, 5]), ref.intensity, rtol=1e-12)
    assert np.isfinite(res.intensity).all()


def test_rays_that_miss_all_escape():
    res = trace(plate(1e-3, 1e-3), 300.0, Beam(5.0, 1e-4, position=(1.0, 0, 0)), FE, n_rays=1000)
    assert res.escaped_W == 5.0 and res.absorbed_W == 0.0 and res.n_hits == 0


def test_trapping_groove_books_lost_power():
    # groove of 10 reflections, a lossless mirror: every ray still inside after K reflections
    tri = v_groove(np.pi / 20, 1e-3, 5e-3)
    beam = Beam(2.0, 1.6e-3 * np.tan(np.pi / 20), profile="tophat")
    res = trace(tri, 300.0, beam, ConstantAbsorptivity(0.0), n_rays=5000, max_reflections=4)
    assert res.lost_trapped_W == pytest.approx(2.0, rel=1e-3) and res.absorbed_W == 0.0
    assert res.balance_residual < 1e-12
    # with A = 0.3: five absorbing hits, then the remaining 0.7^5 is trapped
    res = trace(tri, 300.0, beam, ConstantAbsorptivity(0.3), n_rays=5000, max_reflections=4)
    assert res.absorbed_W == pytest.approx(2.0 * (1 - 0.7**5), rel=1e-3)
    assert res.lost_W == pytest.approx(2.0 * 0.7**5, rel=1e-3)
    # power cut-off: after two hits 0.49 < 0.5 of the initial power → booked lost
    res = trace(tri, 300.0, beam, ConstantAbsorptivity(0.3), n_rays=5000, min_power_fraction=0.5)
    assert res.absorbed_W == pytest.approx(2.0 * 0.51, rel=1e-3)
    assert res.lost_cutoff_W == pytest.approx(2.0 * 0.49, rel=1e-3)
    assert res.balance_residual < 1e-12


def test_zero_power_empty_mesh_and_bad_input():
    tri = plate(1e-3, 1e-3)
    zero = trace(tri, 300.0, Beam(0.0, 1e-4), FE, n_rays=100)
    assert zero.absorbed_W == zero.escaped_W == zero.lost_W == 0.0
    assert not zero.intensity.any() and zero.absorptance == 0.0
    empty = trace(np.zeros((0, 3, 3)), np.zeros(0), Beam(3.0, 1e-4), FE, n_rays=100)
    assert empty.escaped_W == 3.0 and empty.intensity.shape == (0,)
    bad = np.concatenate([tri, tri])
    bad[3, 1, 2] = np.nan
    with pytest.raises(ValueError, match="triangle index 3"):
        trace(bad, 300.0, Beam(1.0, 1e-4), FE, n_rays=10)
    with pytest.raises(ValueError, match="temperature"):
        trace(tri, np.ones(5), Beam(1.0, 1e-4), FE, n_rays=10)
    with pytest.raises(ValueError, match="reflection"):
        trace(tri, 300.0, Beam(1.0, 1e-4), FE, n_rays=10, reflection="glossy")
    with pytest.raises(ValueError, match="n_rays"):
        trace(tri, 300.0, Beam(1.0, 1e-4), FE, n_rays=0)


def test_temperature_selects_table_row_per_triangle():
    tri = plate(1e-3, 1e-3, 1, 1)  # two triangles, one solid, one liquid
    res = trace(tri, np.array([300.0, 2500.0]), Beam(1.0, 4e-3, profile="tophat"), FE,
                n_rays=20_000, seed=1)
    a = res.absorbed_per_triangle / res.intensity.size
    ratio = res.absorbed_per_triangle[1] / res.absorbed_per_triangle[0]
    assert ratio == pytest.approx(FE.absorptance(1.0, 2500.0) / FE.absorptance(1.0, 300.0), rel=0.03)
    assert a.sum() > 0


@pytest.mark.validation
def test_error_falls_as_inverse_sqrt_n_and_faster_with_sobol():
    # Gaussian beam on a square plate of half-width 0.8 w: absorbed = A P erf(0.8 sqrt 2)^2
    w, A = 1e-4, 0.5
    tri = plate(0.8 * w, 0.8 * w)
    exact = A * erf(0.8 * np.sqrt(2)) ** 2
    ns = np.array([1024, 4096, 16384, 65536])
    rms = {}
    for sampling in ("random", "sobol"):
        err = [[trace(tri, 300.0, Beam(1.0, 2 * w), ConstantAbsorptivity(A), n_rays=int(n),
                      seed=s, sampling=sampling).absorbed_W - exact for s in range(12)]
               for n in ns]
        rms[sampling] = np.sqrt(np.mean(np.square(err), axis=1))
    slope_random = np.polyfit(np.log(ns), np.log(rms["random"]), 1)[0]
    slope_sobol = np.polyfit(np.log(ns), np.log(rms["sobol"]), 1)[0]
    # over five disjoint seed sets: random slopes -0.43 .. -0.58, Sobol -0.69 .. -0.87
    assert -0.65 < slope_random < -0.35
    assert slope_sobol < -0.6 and slope_sobol < slope_random - 0.1
    assert rms["sobol"][-1] < 0.2 * rms["random"][-1]


def _write_binary_stl(path, tri):
    rec = np.zeros(len(tri), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = tri
    path.write_bytes(b"\0" * 80 + np.uint32(len(tri)).tobytes() + rec.tobytes())


def test_trace_command_writes_result(tmp_path):
    tri = np.concatenate([plate(2e-3, 2e-3, 2, 2), [[[0, 0, 0], [0, 0, 0], [0, 0, 0]]]])
    mesh = tmp_path / "plate.stl"
    _write_binary_stl(mesh, tri)
    out = tmp_path / "out"
    rc = trace_command([str(mesh), "--power", "100", "--spot-diameter", "1e-3",
                        "--absorptivity", "0.25", "--rays", "5000", "--out", str(out)])
    assert rc == 0
    result = json.loads((out / "result.json").read_text())
    for key in ("incident_W", "absorbed_W", "escaped_W", "lost_W", "absorptance", "n_rays",
                "wall_time_s"):
        assert key in result
    assert result["absorptance"] == pytest.approx(0.25, rel=1e-9)
    assert result["n_rays"] == 5000
    intensity = np.load(out / "intensity.npy")
    assert intensity.shape == (9,) and intensity[8] == 0.0
    area = 0.5 * (2e-3) ** 2  # the STL holds float32 vertices: areas agree to ~1e-7
    assert (intensity[:8] * area).sum() == pytest.approx(result["absorbed_W"], rel=1e-6)
    # ASCII STL of the same triangles, with the iron table and Lambert reflection
    import trimesh

    ascii_path = tmp_path / "plate_ascii.stl"
    m = trimesh.Trimesh(vertices=tri[:8].reshape(-1, 3), faces=np.arange(24).reshape(-1, 3),
                        process=False)
    ascii_path.write_text(trimesh.exchange.stl.export_stl_ascii(m))
    np.testing.assert_allclose(read_stl(ascii_path), tri[:8], rtol=1e-6)
    rc = trace_command([str(ascii_path), "--power", "100", "--spot-diameter", "1e-3",
                        "--optics", str(FE.source), "--temperature", "2500",
                        "--reflection", "lambert", "--sampling", "sobol", "--rays", "4096",
                        "--out", str(out)])
    result = json.loads((out / "result.json").read_text())
    assert result["absorptance"] == pytest.approx(FE.absorptance(1.0, 2500.0), rel=1e-9)


def test_trace_command_rejects_bad_mesh(tmp_path):
    mesh = tmp_path / "bad.stl"
    mesh.write_bytes(b"\0" * 80 + np.uint32(3).tobytes())
    with pytest.raises(SystemExit) as info:
        trace_command([str(mesh), "--power", "1", "--spot-diameter", "1e-3",
                       "--out", str(tmp_path / "o")])
    assert info.value.code == 2
