"""Stiff and extreme cases (DESIGN.md "Numerical honesty", issue 7).

Each case either runs to its end time with every number in ``summary.json`` and in the
particle state finite and the energy book closed (``energy.residual_rel`` < 1e-6), or stops
with ``sph_server.solver.integrator.SolverError`` naming the limit — never NaN in results.

The coupled runs use the ray tracer in-process (``tests.direct_exchange.DirectExchange``);
the two-process path is ``tests/integration/test_cosimulation.py``. Plates are tiny and end
times a few µs so the default run stays fast; ``slow`` variants use finer plates / longer times.

Recoil at Q_s → 0 and Q_s → ∞ through ``surface_state`` is already covered by
``tests/physics/test_recoil.py::test_extreme_inputs_finite_and_bad_inputs_rejected`` (q from
0 and 5e-324 to 1.7e308, finite T_s, p_s and the converged flag) and is not repeated here.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from raytracer_client.beam import Beam
from raytracer_client.optics import ConstantAbsorptivity, OpticsTable
from raytracer_client.tracer import trace
from sph_server.heat import enthalpy as en
from sph_server.solver.integrator import SolverError
from sph_server.base.materials import load_material
from sph_server.heat.phase_change import PhaseChangeStep
from sph_server.base.scene import scene_from_dict
from sph_server.solver.simulation import Simulation
from tests.direct_exchange import run_direct


# ---------------------------------------------------------------------------------------------
# helpers

def plate_doc(*, power, spot, dx, end, interval, material="iron", nx=5, nz=3, rays=2000,
              fluid=True, recoil=True, density_limits=None):
    """A square plate [−nx dx, nx dx]² × [−nz dx, 0] of solid on 3 layers of wall.
    ``density_limits``: ``[fluid] density_limits`` (None: the scene default)."""
    L = nx * dx
    fl = {"c0": 150.0}
    if density_limits is not None:
        fl["density_limits"] = list(density_limits)
    return {"version": 1, "name": "stiff", "dim": 3, "end_time": end, "material": material,
            "physics": {"fluid": fluid, "heat_conduction": True, "gravity": True,
                        "phase_change": True, "recoil": recoil},
            "fluid": fl, "solver": {"dx": dx, "skin_factor": 0.25},
            "output": {"interval": 0.0, "vtk": False},
            "laser": {"power_W": power, "spot_diameter_m": spot, "n_rays": rays, "seed": 3},
            "coupling": {"exchange_interval_s": interval},
            "box": [{"kind": "solid", "lower": [-L, -L, -nz * dx], "upper": [L, L, 0.0],
                     "temperature": 300.0},
                    {"kind": "wall", "lower": [-L, -L, -(nz + 3) * dx], "upper": [L, L, -nz * dx],
                     "temperature": 300.0}]}


def _numbers(obj, path="summary"):
    """Yield (path, value) for every int/float in a JSON document."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _numbers(v, f"{path}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _numbers(v, f"{path}[{i}]")
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        yield path, obj


def assert_finite_results(out_dir, run):
    """Every number in summary.json, and every particle field, is finite."""
    text = (out_dir / "summary.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    summary = json.loads(text)
    bad = [(p, v) for p, v in _numbers(summary) if not math.isfinite(v)]
    assert not bad, bad
    p = run.sim.particles
    for name in ("x", "v", "m", "rho", "p", "h", "T", "q_source"):
        arr = getattr(p, name)
        assert np.isfinite(arr).all(), f"particle field {name} is not finite"
    final = np.load(out_dir / "final_particles.npz")
    for name in ("x", "T"):
        assert np.isfinite(final[name]).all()
    return summary


def coupled(tmp_path, **kw):
    scene = scene_from_dict(plate_doc(**kw), str(tmp_path / "stiff.toml"))
    summary, run, ex = run_direct(scene, tmp_path)
    return assert_finite_results(tmp_path, run), run, ex


# ---------------------------------------------------------------------------------------------
# (1) 20 kW on a 0.1 mm spot (iron): I ~ 2.5e12 W/m², heating-limited dt

def _check_20kW(s, run):
    e = s["energy"]
    assert e["residual_rel"] is not None and abs(e["residual_rel"]) < 1e-6
    assert e["laser_J"] == pytest.approx(20000.0 * s["sim_time_s"], rel=1e-12)
    # the tracer's own balance: incident = absorbed + escaped + lost
    assert e["absorbed_J"] + e["escaped_J"] + e["lost_J"] == pytest.approx(e["laser_J"], rel=1e-9)
    assert 0.2 < e["absorbed_J"] / e["laser_J"] < 0.9
    st = s["stability"]
    # the stiff part is the heating: it must govern, and dt must resolve 10 % of c_s·100 K
    assert max(st["governing"], key=st["governing"].get) == "heating"
    assert st["rejected_steps"] == 0
    assert 1e-11 < st["smallest_dt"] < 1e-8
    assert s["sim_time_s"] == pytest.approx(run.scene.end_time, rel=1e-12)


def test_20kW_on_a_tenth_mm_spot_stays_bounded(tmp_path):
    s, run, _ = coupled(tmp_path, power=20000.0, spot=1e-4, dx=20e-6, end=1e-6, interval=1e-6)
    _check_20kW(s, run)
    # before any particle evaporates every absorbed watt is deposited or booked lost
    e = s["energy"]
    assert s["particles_evaporated"] == 0
    assert e["deposited_J"] + e["source_lost_J"] == pytest.approx(e["absorbed_J"], rel=1e-6)
    # the spot really is heated in the one interval (well above 300 K), yet stays finite
    assert run.sim.particles.T.max() > 1500.0


@pytest.mark.slow
def test_20kW_on_a_tenth_mm_spot_longer_finer_plate(tmp_path):
    s, run, _ = coupled(tmp_path, power=20000.0, spot=1e-4, dx=20e-6, end=4e-6, interval=2e-6,
                        nx=8, nz=6, rays=5000)
    _check_20kW(s, run)
    assert s["particles_evaporated"] > 0
    assert all(k["depth_m"] >= 0 and math.isfinite(k["aspect_ratio"]) for k in s["keyhole"])


# ---------------------------------------------------------------------------------------------
# (2) aluminium at coarse resolution: its diffusivity (≈ 7x iron's) sets dt

def test_aluminium_coarse_dt_is_the_diffusion_limit(tmp_path):
    s, run, _ = coupled(tmp_path, power=300.0, spot=3e-4, dx=40e-6, end=2e-5, interval=1e-5,
                        material="aluminium", nx=6, nz=4)
    st = s["stability"]
    gov = st["governing"]
    assert max(gov, key=gov.get) == "diffusion", gov
    al = load_material("aluminium")
    h = run.sim.h
    # dt = 0.1 h² / α_max, α = k(T)/(ρ c) with the particles' own ρ (summation density, lower
    # at the plate's free faces): bounded by α(300 K, ρ_s) and the table's peak k at the lowest ρ
    rho_min = float(run.sim.particles.rho.min())
    assert 0.8 * al.rho_s < rho_min <= al.rho_s
    dt_hi = 0.1 * h * h * al.rho_s * al.c_s / al.k_s
    dt_lo = 0.1 * h * h * rho_min * al.c_s / max(al.k_s_values)
    assert dt_lo * (1 - 1e-3) <= st["smallest_dt"] <= dt_hi * (1 + 1e-3)
    assert st["smallest_dt"] < 1e-5  # far below the exchange interval: diffusion is the stiff part
    fe = load_material("iron")  # the same plate in iron could take ~7x longer steps
    assert (al.k_s / (al.rho_s * al.c_s)) / (fe.k_s / (fe.rho_s * fe.c_s)) > 5
    assert s["steps"] >= run.scene.end_time / dt_hi
    e = s["energy"]
    assert abs(e["residual_rel"]) < 1e-6 and e["deposited_J"] > 0


# ---------------------------------------------------------------------------------------------
# (3) zero power: a laser section with P = 0 W

def test_zero_power_runs_and_changes_nothing(tmp_path):
    s, run, ex = coupled(tmp_path, power=0.0, spot=3e-4, dx=40e-6, end=2e-5, interval=1e-5,
                         nx=4, nz=3)
    e = s["energy"]
    assert e["laser_J"] == e["absorbed_J"] == e["deposited_J"] == 0.0
    assert e["residual_rel"] is None  # no deposit: no relative residual (JSON null, not NaN)
    h0 = load_material("iron").c_s * 300.0
    np.testing.assert_allclose(run.sim.particles.h, h0, rtol=1e-12)
    assert abs(e["enthalpy_gain_J"]) <= 1e-12 * float(np.sum(run.sim.particles.m * h0))
    assert s["particles_evaporated"] == 0 and s["exchanges"] == 2
    assert all(not r.intensity.any() for r in ex.results)
    assert all(k["depth_m"] == 0.0 for k in s["keyhole"])


# ---------------------------------------------------------------------------------------------
# (4) a deep narrow keyhole that traps rays (ray tracer alone)

def deep_cone(radius, depth, n_theta=24, n_z=40):
    """Closed cone, apex (0,0,−depth), rim radius at z = 0: (m, 3, 3) float64, m."""
    th = np.linspace(0.0, 2.0 * np.pi, n_theta + 1)
    zs = np.linspace(-depth, 0.0, n_z + 1)
    rs = radius * (zs + depth) / depth
    tri = []
    for k in range(n_z):
        for i in range(n_theta):
            a = (rs[k] * np.cos(th[i]), rs[k] * np.sin(th[i]), zs[k])
            b = (rs[k] * np.cos(th[i + 1]), rs[k] * np.sin(th[i + 1]), zs[k])
            c = (rs[k + 1] * np.cos(th[i + 1]), rs[k + 1] * np.sin(th[i + 1]), zs[k + 1])
            d = (rs[k + 1] * np.cos(th[i]), rs[k + 1] * np.sin(th[i]), zs[k + 1])
            if k > 0:
                tri.append((a, b, c))
            tri.append((a, c, d))
    return np.array(tri, dtype=np.float64)


def _balance(res):
    total = res.absorbed_W + res.escaped_W + res.lost_W
    assert abs(total - res.incident_W) <= 1e-9 * res.incident_W
    assert np.isfinite(res.intensity).all() and (res.intensity >= 0).all()
    assert np.isfinite(res.absorbed_per_triangle).all()
    assert res.absorbed_per_triangle.sum() == pytest.approx(res.absorbed_W, rel=1e-9)


@pytest.mark.parametrize("reflection", ["specular", "lambert"])
def test_deep_narrow_keyhole_traps_rays_and_books_them(reflection):
    # aspect ratio 20 (half-angle 1.4°): a specular ray needs ~30 reflections to turn back
    tri = deep_cone(50e-6, 2e-3)
    beam = Beam(1000.0, 90e-6, profile="tophat")
    fe = OpticsTable.builtin("iron")
    few = trace(tri, 3000.0, beam, fe, n_rays=4000, max_reflections=3, seed=1, reflection=reflection)
    _balance(few)
    assert few.lost_trapped_W > 0.05 * few.incident_W  # the limit was hit and booked
    assert few.lost_W == pytest.approx(few.lost_cutoff_W + few.lost_trapped_W, rel=1e-12)
    many = trace(tri, 3000.0, beam, fe, n_rays=4000, max_reflections=200, seed=1,
                 reflection=reflection)
    _balance(many)
    # followed further, most of the trapped power is absorbed: the cavity is nearly black
    assert many.lost_trapped_W < 0.2 * few.lost_trapped_W
    assert many.absorbed_W > few.absorbed_W
    assert many.absorptance > 0.8
    # lossless walls: nothing can be absorbed, everything escapes or is booked trapped
    mirror = trace(tri, 300.0, beam, ConstantAbsorptivity(0.0), n_rays=2000, max_reflections=5,
                   seed=1, reflection=reflection)
    _balance(mirror)
    assert mirror.absorbed_W == 0.0
    assert mirror.lost_trapped_W > 0.5 * mirror.incident_W


# ---------------------------------------------------------------------------------------------
# (5) all particles near the beam evaporating: very high power on a thin plate

DX_EVAP = 20e-6
WIDE = (0.0, 1e9)  # density limits that take out only particles with rho < 0


@pytest.fixture(scope="module")
def evaporating_run(tmp_path_factory):
    """20 kW on a 0.1 mm spot over a 3-layer plate for 4 µs (four exchanges): particles at
    the centre are thrown out by the recoil and evaporate, the sources follow the beam to the
    matter below (default ``coupling.source_follow = "beam"``; with the paper's fixed
    per-particle sources the first particle evaporates already after 2 µs)."""
    # these runs follow particles to the end of evaporation: with the default density limits
    # (0.7-1.3 rho0) the hottest ones of this 3-layer plate are taken out for their density
    # first (booked as ejected); the limits here keep every particle with rho >= 0
    return coupled(tmp_path_factory.mktemp("evap"), power=20000.0, spot=1e-4, dx=DX_EVAP,
                   end=4e-6, interval=1e-6, density_limits=WIDE)


def _check_evaporating(s):
    assert s["particles_evaporated"] > 0
    e = s["energy"]
    assert abs(e["residual_rel"]) < 1e-6
    assert (s["particles_final"]
            == s["particles_initial"] - s["particles_evaporated"] - s["particles_ejected"])
    assert e["evaporated_J"] > 0 and s["evaporated_mass_kg"] > 0
    # what left as vapour carried at least the enthalpy at the end of evaporation
    h_ev1 = en.h_evap_end(en.thermo_params_table([load_material("iron")])[0])
    assert e["evaporated_J"] >= h_ev1 * s["evaporated_mass_kg"] * (1 - 1e-12)


def test_thin_plate_under_20kW_evaporates_and_keeps_the_book(evaporating_run):
    s, _, _ = evaporating_run
    _check_evaporating(s)


def test_paper_fixed_sources_evaporate_the_centre_in_two_exchanges(tmp_path):
    """``coupling.source_follow = "none"`` (the paper's per-particle sources): the heated
    centre particles keep their source wherever the recoil throws them and evaporate within
    2 µs; the book closes as with following sources."""
    doc = plate_doc(power=20000.0, spot=1e-4, dx=DX_EVAP, end=2e-6, interval=1e-6,
                    density_limits=WIDE)
    doc["coupling"]["source_follow"] = "none"
    scene = scene_from_dict(doc, str(tmp_path / "stiff.toml"))
    s, run, _ = run_direct(scene, tmp_path)
    assert_finite_results(tmp_path, run)
    _check_evaporating(s)
    assert all(e["followed_W"] == 0.0 for e in s["exchange_log"])


def test_absorbed_power_is_deposited_or_booked_when_particles_evaporate(evaporating_run):
    s, _, _ = evaporating_run
    assert s["particles_evaporated"] > 0
    e = s["energy"]
    assert e["deposited_J"] + e["source_lost_J"] == pytest.approx(e["absorbed_J"], rel=1e-6)
    # the sources followed the beam once the centre was gone
    assert sum(x["followed_W"] for x in s["exchange_log"]) > 0


@pytest.mark.slow
def test_two_layer_plate_under_20kW_for_6us(tmp_path):
    s, run, _ = coupled(tmp_path, power=20000.0, spot=1e-4, dx=20e-6, end=6e-6, interval=2e-6, nz=2,
                        density_limits=WIDE)
    _check_evaporating(s)
    assert s["particles_evaporated"] + s["particles_ejected"] >= 10
    # the top layer on the beam axis is gone (evaporated or thrown out)
    p = run.sim.particles
    r = np.hypot(p.x[:, 0], p.x[:, 1])
    assert not np.any((r < 0.5 * DX_EVAP) & (p.x[:, 2] > -0.5 * DX_EVAP) & (p.kind != 2))


def test_dt_min_above_the_heating_limit_stops_with_its_name(tmp_path):
    doc = plate_doc(power=20000.0, spot=1e-4, dx=20e-6, end=1e-6, interval=1e-6, nx=4, nz=2)
    doc["solver"]["dt_min"] = 1e-8  # the heating limit needs ~1e-9 s here
    scene = scene_from_dict(doc, str(tmp_path / "stiff.toml"))
    with pytest.raises(SolverError, match=r"limit 'heating' is below solver\.dt_min"):
        run_direct(scene, tmp_path)
    assert not (tmp_path / "summary.json").exists()  # no half-written results


# ---------------------------------------------------------------------------------------------
# (6) a particle going from solid to vapour in one step

DX6 = 20e-6


def _block():
    doc = {"version": 1, "name": "block", "dim": 3, "end_time": 1e-3, "material": "iron",
           "physics": {"fluid": False, "heat_conduction": True, "gravity": False,
                       "phase_change": True},
           "solver": {"dx": DX6},
           "box": [{"kind": "solid", "lower": [0, 0, 0], "upper": [6 * DX6, 6 * DX6, 6 * DX6],
                    "temperature": 300.0}]}
    return Simulation.from_scene(scene_from_dict(doc, "block"))


def test_solid_to_vapour_in_one_step_conserves_energy():
    sim = _block()
    p = sim.particles
    params = sim.params_table[0]
    h_ev1 = en.h_evap_end(params)
    # the stiff case that the scene's heating limit (a phase-change scene has one) keeps a run
    # out of: without it the step is the diffusion limit's, whatever the source
    sim.terms.remove(sim.term("heating_limit"))
    sim.refresh_neighbours()
    dt_expected = min(sim.time_step_limits().values())
    hot = int(np.argmin(np.sum((p.x - 3 * DX6) ** 2, axis=1)))
    q = np.zeros(p.n)
    q[hot] = 3.0 * h_ev1 / dt_expected  # three times what it takes to vaporise, in one step
    sim.set_heat_source(q)
    E0 = float(np.sum(p.m * p.h))
    m_hot = float(p.m[hot])
    n0 = p.n
    dt = sim.step()
    assert dt == pytest.approx(dt_expected, rel=1e-12)
    E_in = dt * m_hot * q[hot]
    assert np.all(sim.particles.phase == 0)  # phase is only updated by the after-step
    assert sim.particles.h.max() > h_ev1
    step = sim.term("phase_change").step  # the scene's own after-step
    n_ev = step(sim)
    p = sim.particles
    assert n_ev == 1 and p.n == n0 - 1
    assert step.evaporated_mass == m_hot
    # Σ m h (kept) + E_evaporated = E0 + what the source put in (round-off only)
    assert float(np.sum(p.m * p.h)) + step.evaporated_energy == pytest.approx(E0 + E_in, rel=1e-12)
    assert np.isfinite(p.T).all() and np.isfinite(p.h).all() and p.T.max() < 1e5
    # the neighbours it heated in that step may melt but stay finite; the step goes on
    sim.set_heat_source(np.zeros(p.n))
    sim.step()
    assert np.isfinite(sim.particles.h).all()


def test_non_finite_heat_source_is_refused_by_name():
    sim = _block()
    q = np.zeros(sim.particles.n)
    q[0] = np.inf
    with pytest.raises(ValueError, match="q_source contains non-finite"):
        sim.set_heat_source(q)
