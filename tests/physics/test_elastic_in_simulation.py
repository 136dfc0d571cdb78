"""The thermo-elastic solid inside the core ``Simulation`` (``[physics] solid = "elastic"``).

* free thermal expansion of a uniformly heated 2D iron block (plane stress): strain
  alpha_lin dT in both axes, stress free afterwards;
* longitudinal vibration of a free-free thin bar: period 2 L / sqrt(E / rho);
* the in-simulation kernel against the standalone reference ``ElasticSolid`` (same
  formulas): same trajectory of a free block;
* fluid-solid coupling: a melt drop hitting a free solid conserves total momentum (the
  solid takes the exact reaction of the Adami wall force);
* melting: a hot spot's particles become fluid (S = 0, Tait pressure), everything finite;
* checkpoint / resume with S is bit for bit;
* the ``[physics] solid`` switch refuses unknown values; the rigid default leaves solids fixed;
* a column on wall particles under its weight (the wall clamp): static stress and shortening;
* the shipped scene ``scenes/thermal_expansion_block.toml`` (a block hotter than its
  stress-free lattice) runs through ``run_scene``.
"""

from __future__ import annotations

import math

from pathlib import Path

import numpy as np
import pytest

import sph_server
from sph_server.base import particles as P
from sph_server.solid.elastic_solid import elastic_moduli
from sph_server.solid.standalone import ElasticSolid
from sph_server.heat.enthalpy import h_liquidus, thermo_params
from sph_server.base.materials import load_material
from sph_server.heat.phase_change import PhaseChangeStep
from sph_server.base.scene import SceneError, scene_from_dict
from sph_server.solver.simulation import Simulation
from sph_server.fluid.wcsph import tait_pressure

IRON = load_material("iron")
DX = 1e-3


@pytest.fixture(autouse=True)
def one_thread():
    """These scenes have 100-300 particles and run hundreds of steps: one numba thread,
    as the runner chooses below 20 000 particles (on a busy machine the thread barriers
    of ~10 parallel kernels per step cost more than the work)."""
    import numba

    old = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(old)


def scene(boxes, physics=None, fluid=None, solver=None, dim=2, material="iron"):
    """A scene with an elastic iron solid, no fluid, no gravity unless given."""
    ph = {"fluid": False, "heat_conduction": False, "gravity": False, "solid": "elastic"}
    ph.update(physics or {})
    doc = {"version": 1, "name": "elastic", "dim": dim, "end_time": 1.0, "material": material,
           "physics": ph, "solver": {"dx": DX, **(solver or {})}, "box": boxes}
    if fluid is not None:
        doc["fluid"] = fluid
    return scene_from_dict(doc)


def soft_iron(tmp_path, E=2.0e9):
    """Iron with a 100x lower Young's modulus (a user material file): elastic waves at
    ~500 m/s, so that a fluid-solid impact takes a few hundred steps, not thousands."""
    src = (Path(sph_server.__file__).parent / "data" / "iron.toml").read_text()
    assert src.count("value = 211.0e9") == 1
    path = tmp_path / "soft_iron.toml"
    path.write_text(src.replace("value = 211.0e9", f"value = {E!r}"))
    return str(path)


def solid_box(nx, ny, x0=0.0, y0=0.0, **kw):
    return {"kind": "solid", "lower": [x0, y0], "upper": [x0 + nx * DX, y0 + ny * DX], **kw}


@pytest.mark.validation
def test_free_thermal_expansion_is_alpha_dT():
    """10x10 block heated uniformly by 500 K through the heat source over 5 wave transits,
    then left to ring down: strain within 5 % of alpha dT in both axes (measured 1.0032),
    and the pressure back below 2 % of the constrained thermal stress K alpha dT."""
    n, dT = 10, 500.0
    sim = Simulation.from_scene(scene([solid_box(n, n)], {"solid_viscosity": 1.0}))
    p = sim.particles
    x0 = p.x.copy()
    ramp = 5 * n * DX / sim.c_solid
    sim.set_heat_source(np.full(p.n, IRON.c_s * dT / ramp))
    sim.advance_to(ramp)
    sim.set_heat_source(np.zeros(p.n))
    sim.advance_to(6 * ramp)
    assert np.allclose(p.T, 300.0 + dT, rtol=1e-9)
    assert sim.stats.governing.get("elastic", 0) > 0.9 * sim.stats.steps
    for ax in (0, 1):
        L0 = np.ptp(x0[:, ax])
        strain = np.ptp(p.x[:, ax]) / L0 - 1.0
        assert abs(strain / (IRON.alpha_lin * dT) - 1.0) < 0.05, (ax, strain)
    solid = sim.solid.view(bool)
    assert np.all(solid)
    assert np.max(np.abs(p.p)) < 0.02 * sim.K * IRON.alpha_lin * dT
    # pure expansion: the deviatoric stress stays small
    assert np.max(np.abs(sim.S)) < 0.02 * sim.K * IRON.alpha_lin * dT


@pytest.mark.validation
def test_bar_longitudinal_period():
    """Free-free bar 40 x 8 particles, mode 1 (v = v0 cos(pi x / L)): the mean velocity of
    the left half crosses zero at T/4 and 3T/4, T = 2 L / sqrt(E / rho_s).  Tolerance 10 %
    (the standalone solid measured 4.5 % long: SPH free surfaces soften a thin bar)."""
    nx, ny = 40, 8
    sim = Simulation.from_scene(scene([solid_box(nx, ny)],
                                      {"solid_viscosity": 0.1, "solid_artificial_stress": 0.0}))
    p = sim.particles
    length = nx * DX
    c_bar = math.sqrt(IRON.E / IRON.rho_s)
    p.v[:, 0] = 1e-3 * c_bar * np.cos(math.pi * p.x[:, 0] / length)
    sim.refresh()
    period = 2 * length / c_bar
    # the left half, by identity (rows are re-sorted at neighbour rebuilds)
    tag = np.flatnonzero(p.x[:, 0] < length / 2)
    left_mask = np.zeros(p.n, dtype=bool)
    left_mask[tag] = True
    sim.add_permute_listener(lambda order: left_mask.__setitem__(slice(None), left_mask[order]))
    ts, us = [], []
    while sim.t < period:
        sim.step()
        ts.append(sim.t)
        us.append(p.v[left_mask, 0].mean())
    ts, us = np.array(ts), np.array(us)
    k = np.flatnonzero(us[:-1] * us[1:] < 0)
    zc = ts[k] - us[k] * (ts[k + 1] - ts[k]) / (us[k + 1] - us[k])
    assert zc.shape[0] == 2, zc
    measured = 2 * (zc[1] - zc[0])
    assert abs(measured / period - 1.0) < 0.10, measured / period


def test_matches_the_standalone_reference():
    """A free 8x8 block with a shearing and stretching initial velocity: the solid inside
    Simulation (same cfl, no fluid, no walls) follows ``ElasticSolid`` step by step
    (measured: identical to the last bit, the lattice order being the same)."""
    n = 8
    sim = Simulation.from_scene(scene([solid_box(n, n)], {"solid_viscosity": 0.5},
                                      solver={"cfl": 0.3}))
    p = sim.particles
    ref = ElasticSolid(p.x.copy(), DX, IRON.rho_s, IRON.E, IRON.nu, IRON.alpha_lin,
                       T_ref=300.0, T=300.0, alpha_av=0.5, eps_as=0.3)
    x_init = p.x.copy()
    c = sim.c_solid
    v0 = 2e-3 * c * np.c_[np.sin(p.x[:, 1] / (n * DX) * math.pi),
                          (p.x[:, 1] - 0.5 * n * DX) / (n * DX)]
    p.v[:] = v0
    ref.v[:] = v0
    sim.refresh()
    ref._rates(ref.a, ref.drho, ref.dS)
    rows = np.arange(p.n)
    sim.add_permute_listener(lambda order: rows.__setitem__(slice(None), rows[order]))
    for _ in range(60):
        dt = sim.step()
        ref.step(dt)
    assert sim.c_solid == pytest.approx(ref.c_p, rel=1e-12)
    moved = np.max(np.abs(ref.x - x_init))  # 3e-5 m: 3 % of dx
    err = np.max(np.abs(p.x - ref.x[rows]))
    assert err < 1e-6 * moved, (err, moved)
    s_err = np.max(np.abs(sim.S - ref.S[rows]))
    assert s_err < 1e-6 * np.max(np.abs(ref.S)), s_err


def test_drop_on_free_solid_conserves_momentum(tmp_path):
    """A melt drop thrown at a free elastic block (no gravity, no walls; a soft iron so the
    run is short): total momentum sum m v is constant to round-off, so the solid takes
    exactly the reaction of the force the melt feels from it; the block is set moving."""
    boxes = [solid_box(10, 6),
             {"kind": "fluid", "lower": [3 * DX, 7 * DX], "upper": [7 * DX, 11 * DX],
              "velocity": [0.0, -5.0]}]
    sim = Simulation.from_scene(scene(boxes, {"fluid": True, "laminar_viscosity": True},
                                      fluid={"c0": 60.0, "rho0": IRON.rho_s, "nu": 1e-4},
                                      material=soft_iron(tmp_path)))
    p = sim.particles
    mom0 = (p.m[:, None] * p.v).sum(axis=0)
    scale = np.sum(p.m * np.linalg.norm(p.v, axis=1))
    t_end = 1.5 * DX / 5.0
    sim.advance_to(t_end)
    mom = (p.m[:, None] * p.v).sum(axis=0)
    assert np.all(np.abs(mom - mom0) < 1e-10 * scale), (mom - mom0) / scale
    solid = sim.solid.view(bool)
    assert (p.m[solid] * p.v[solid, 1]).sum() < -0.05 * scale  # the drop pushed it down
    assert np.all(np.isfinite(p.x)) and np.all(np.isfinite(sim.S))
    assert sim.stats.governing.get("elastic", 0) > 0


def test_hot_spot_melts_into_fluid():
    """Top-centre particles of a block on a wall, heated past the liquidus, melt after the
    first step (PhaseChangeStep, as the runner applies it): phase 1, in ``mobile``, S = 0,
    Tait pressure; their solid neighbours keep moving elastically; nothing turns non-finite
    and the block stays on the wall.  (The sudden heating is a thermal shock: for that one
    step the hot solid particles hold ~5 GPa — a stress test of the switch.)"""
    boxes = [solid_box(12, 6, y0=0.0),
             {"kind": "wall", "lower": [-3 * DX, -3 * DX], "upper": [15 * DX, 0.0]}]
    sc = scene(boxes, {"fluid": True, "gravity": True, "phase_change": True,
                       "heat_conduction": True},
               fluid={"c0": 50.0, "rho0": IRON.rho_s})
    sim = Simulation.from_scene(sc)
    p = sim.particles
    prm = thermo_params(IRON)
    hot = (np.abs(p.x[:, 0] - 6 * DX) < 2 * DX) & (p.x[:, 1] > 4 * DX) & (p.kind == P.KIND_MATTER)
    ids = np.zeros(p.n, dtype=np.int64)
    ids[:] = np.arange(p.n)
    sim.add_permute_listener(lambda order: ids.__setitem__(slice(None), ids[order]))
    hot_ids = np.flatnonzero(hot)
    p.h[hot] = h_liquidus(prm) + 0.2 * IRON.H_f
    sim.refresh()
    phase_step = PhaseChangeStep(sim)
    for k in range(150):
        sim.step()
        phase_step(sim)
        if k == 0:
            melted = np.isin(ids, hot_ids)
            assert np.all(p.phase[melted] == P.PHASE_LIQUID)
            assert np.all(sim.mobile[melted] == 1) and np.all(sim.solid[melted] == 0)
    melted = np.isin(ids, hot_ids)
    assert melted.sum() == hot_ids.size
    assert np.all(sim.S[melted] == 0.0)
    liquid = p.phase == P.PHASE_LIQUID
    expect = np.array([tait_pressure(r, sim.rho0, sim.B, sim.gamma, sim.p_bg)
                       for r in p.rho[liquid]])
    # p holds the pressure of the last rate evaluation (predicted state): close to Tait(rho)
    assert np.allclose(p.p[liquid], expect, rtol=0.05, atol=1e-3 * sim.B)
    solid = sim.solid.view(bool)
    assert np.max(np.abs(sim.S[solid])) > 0.0  # the cold solid carries stress
    for arr in (p.x, p.v, p.rho, p.p, p.h, sim.S):
        assert np.all(np.isfinite(arr))
    assert p.x[p.kind == P.KIND_MATTER, 1].min() > -0.5 * DX


def test_resume_with_stress_is_bit_for_bit():
    boxes = [solid_box(8, 5),
             {"kind": "fluid", "lower": [2 * DX, 6 * DX], "upper": [6 * DX, 9 * DX],
              "velocity": [1.0, -3.0]}]
    sc = scene(boxes, {"fluid": True}, fluid={"c0": 60.0, "rho0": IRON.rho_s})
    sim = Simulation.from_scene(sc)
    for _ in range(20):
        sim.step()
    state = {k: np.copy(v) for k, v in sim.state().items()}
    stats = sim.stats.as_dict()
    for _ in range(40):
        sim.step()
    resumed = Simulation.from_state(sc, state, stats)
    for _ in range(40):
        resumed.step()
    a, b = sim.state(), resumed.state()
    assert a.keys() == b.keys() and "solid_S" in a
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    assert np.max(np.abs(sim.S)) > 0.0
    rigid = scene(boxes, {"fluid": True, "solid": "rigid"}, fluid={"c0": 60.0, "rho0": IRON.rho_s})
    state_rigid = Simulation.from_scene(rigid).state()
    with pytest.raises(ValueError, match="physics.solid = 'rigid'"):
        Simulation.from_state(sc, state_rigid)


def test_solid_switch_is_validated():
    with pytest.raises(SceneError, match=r"'physics\.solid' must be 'rigid' or 'elastic', "
                                         r"got 'plastic'"):
        scene([solid_box(3, 3)], {"solid": "plastic"})
    with pytest.raises(SceneError, match="solid_artificial_stress"):
        scene([solid_box(3, 3)], {"solid_artificial_stress": -1.0})
    with pytest.raises(SceneError, match="solid_T_ref"):
        scene([solid_box(3, 3)], {"solid_T_ref": -5.0})
    doc = {"version": 1, "name": "x", "dim": 2, "end_time": 1.0,
           "physics": {"fluid": False, "solid": "elastic"}, "solver": {"dx": DX},
           "box": [dict(solid_box(3, 3), density=1000.0)]}
    with pytest.raises(SceneError, match="needs a material"):
        Simulation.from_scene(scene_from_dict(doc))


def test_rigid_default_keeps_solids_fixed():
    """Default ``solid = "rigid"``: solid particles neither move nor carry a stress."""
    boxes = [solid_box(6, 3),
             {"kind": "fluid", "lower": [1 * DX, 4 * DX], "upper": [5 * DX, 7 * DX],
              "velocity": [0.0, -3.0]}]
    sc = scene(boxes, {"fluid": True, "solid": "rigid"}, fluid={"c0": 60.0, "rho0": IRON.rho_s})
    assert sc.physics.solid == "rigid"
    sim = Simulation.from_scene(sc)
    p = sim.particles
    solid = (p.kind == P.KIND_MATTER) & (p.phase == P.PHASE_SOLID)
    xs = np.sort(p.x[solid], axis=0)
    sim.advance_to(1.5 * DX / 3.0)
    solid = (p.kind == P.KIND_MATTER) & (p.phase == P.PHASE_SOLID)
    assert np.array_equal(np.sort(p.x[solid], axis=0), xs)
    assert sim.moving is sim.mobile and sim.S.size == 0 and "solid_S" not in sim.state()
    assert "elastic" not in sim.time_step_limits()


@pytest.mark.validation
def test_shipped_expansion_scene(tmp_path):
    """``scenes/thermal_expansion_block.toml`` through ``run_scene`` (what ``keyhole run``
    does for a scene without laser): the block starts at 800 K on a lattice stress free at
    300 K, so its first frame holds the constrained thermal pressure exactly,
    ``p = c^2 rho_s (1 - (1 + alpha dT)^-dim)`` (plane stress: c^2 rho_s = K), and its last
    frame has expanded by alpha dT within 5 % (measured 0.988) with the ringing damped."""
    import meshio

    from sph_server.run import run_scene
    from sph_server.base.scene import load_scene

    path = Path(__file__).resolve().parents[2] / "scenes" / "thermal_expansion_block.toml"
    sc = load_scene(path)
    assert sc.physics.solid == "elastic" and sc.physics.solid_T_ref == 300.0
    summary = run_scene(path, tmp_path / "out")
    assert summary["stability"]["rejected_steps"] == 0
    assert summary["stability"]["governing"]["elastic"] > 0.9 * summary["steps"]
    frames = sorted((tmp_path / "out" / "frames").glob("*.vtu"))
    dT = sc.boxes[0].temperature - 300.0
    K, _ = elastic_moduli(IRON.E, IRON.nu, 2)
    first, last = meshio.read(frames[0]), meshio.read(frames[-1])
    p_exact = K * (1.0 - (1.0 + IRON.alpha_lin * dT) ** -2)
    assert np.allclose(first.point_data["p"], p_exact, rtol=1e-12)
    L0 = np.ptp(first.points[:, 0])
    for ax in (0, 1):
        strain = np.ptp(last.points[:, ax]) / L0 - 1.0
        assert abs(strain / (IRON.alpha_lin * dT) - 1.0) < 0.05, (ax, strain)
    assert np.max(np.abs(last.point_data["p"])) < 0.05 * p_exact
    # the frames carry the solid's von Mises stress (finite, >= 0, not all zero while ringing)
    vm = [meshio.read(f).point_data["von_mises"] for f in frames]
    assert all(np.isfinite(v).all() and (v >= 0).all() for v in vm)
    assert max(v.max() for v in vm) > 0


def test_von_mises_of_pure_shear_and_uniaxial_stress():
    """sqrt(3/2 S:S): pure shear tau -> sqrt(3) tau; uniaxial s -> s."""
    from sph_server.run.output import von_mises

    tau, s_ax = 2.0e6, 5.0e6
    shear = np.zeros((1, 3, 3))
    shear[0, 0, 1] = shear[0, 1, 0] = tau
    uni = (s_ax * np.diag([2 / 3, -1 / 3, -1 / 3]))[None]
    assert von_mises(shear)[0] == pytest.approx(np.sqrt(3) * tau, rel=1e-14)
    assert von_mises(uni)[0] == pytest.approx(s_ax, rel=1e-14)


@pytest.mark.validation
def test_free_expansion_3d():
    """3D: a 6x6x6 block at 800 K on a lattice stress free at 300 K starts with the exact
    constrained pressure K (1 - (1 + alpha dT)^-3) and expands by alpha dT in every axis
    within 5 % after 40 wave transits (measured 0.991)."""
    n, dx = 6, 1e-4
    doc = {"version": 1, "name": "b3", "dim": 3, "end_time": 1.0, "material": "iron",
           "physics": {"fluid": False, "gravity": False, "solid": "elastic",
                       "solid_T_ref": 300.0, "solid_viscosity": 1.0},
           "solver": {"dx": dx},
           "box": [{"kind": "solid", "lower": [0.0] * 3, "upper": [n * dx] * 3,
                    "temperature": 800.0}]}
    sim = Simulation.from_scene(scene_from_dict(doc))
    p = sim.particles
    dT = 500.0
    K, _ = elastic_moduli(IRON.E, IRON.nu, 3)
    assert np.allclose(p.p, K * (1.0 - (1.0 + IRON.alpha_lin * dT) ** -3), rtol=1e-12)
    x0 = p.x.copy()
    sim.advance_to(40 * n * dx / sim.c_solid)
    for ax in range(3):
        strain = np.ptp(p.x[:, ax]) / np.ptp(x0[:, ax]) - 1.0
        assert abs(strain / (IRON.alpha_lin * dT) - 1.0) < 0.05, (ax, strain)
    assert np.max(np.abs(p.p)) < 0.01 * 3 * K * IRON.alpha_lin * dT


def column_under_gravity(solver=None, mass_scaling=1.0, support="clamp", record=None, periods=8):
    """The 6 x 16 iron column on wall particles (``[physics] solid_support``: the clamp by
    default) under g = 2e6 m/s^2, run for 8
    quarter-wave periods 4 H sqrt(s) / c_bar; returns ``(sim, ratio_p, ratio_d)``: the
    time-averaged mid-column pressure over ``rho g (H - z)/2`` and the top shortening over
    ``rho g H^2 / (2 E)`` (plane stress, free sides). ``solver``: extra ``[solver]`` keys.
    ``periods``: the run's length in those periods. ``record``: a dict that gets
    ``bottom_z`` (m), the time-averaged height of the bottom row (initially at DX/2), and
    ``g`` (m/s^2)."""
    nx, nz, g = 6, 16, 2e6
    boxes = [solid_box(nx, nz),
             {"kind": "wall", "lower": [-3 * DX, -3 * DX], "upper": [(nx + 3) * DX, 0.0]}]
    sim = Simulation.from_scene(scene(boxes, {"gravity": True, "solid_viscosity": 1.0,
                                              "solid_support": support},
                                      fluid={"g": g}, solver=solver))
    p = sim.particles
    H = nz * DX
    period = 4 * H / math.sqrt(IRON.E / IRON.rho_s) * math.sqrt(mass_scaling)
    ids = np.arange(p.n)
    sim.add_permute_listener(lambda order: ids.__setitem__(slice(None), ids[order]))
    z_init = p.x[:, 1].copy()
    solid_init = sim.solid.view(bool).copy()
    p_sum = np.zeros(p.n)
    top_sum = 0.0
    bottom_sum = 0.0
    bottom_row = solid_init & (z_init > 0.0) & (z_init < DX)
    while sim.t < periods * period:
        dt = sim.step()
        p_sum[ids] += p.p * dt
        top_sum += p.x[sim.solid.view(bool), 1].max() * dt
        if record is not None:
            rows = np.empty(p.n, dtype=bool)
            rows[:] = bottom_row[ids]
            bottom_sum += p.x[rows, 1].mean() * dt
    if record is not None:
        record["bottom_z"] = bottom_sum / sim.t
        record["g"] = g
    p_mean = p_sum / sim.t
    mid = solid_init & (z_init > 4 * DX) & (z_init < 12 * DX)
    ratio_p = np.mean(p_mean[mid] / (IRON.rho_s * g * (H - z_init[mid]) / 2))
    shortening = (H - 0.5 * DX) - top_sum / sim.t
    ratio_d = shortening / (IRON.rho_s * g * H ** 2 / (2 * IRON.E))
    return sim, ratio_p, ratio_d


@pytest.mark.validation
def test_column_on_wall_under_its_weight():
    """A 6 x 16 column standing on wall particles (the clamp) under a strong gravity
    g = 2e6 m/s^2, switched on at t = 0: averaged over 8 quarter-wave periods 4 H / c the
    column rings about its static state, plane stress with free sides:
    ``sigma_zz = -rho g (H - z)``, ``p = rho g (H - z)/2``, top shortening
    ``rho g H^2 / (2 E)``.  Measured: mid-column pressure 1.08, shortening 1.13 of the
    analytic values (SPH softness: the bar's wave period is 4.5 % long, E_eff ~ 0.92 E).
    Tolerances 12 % and 20 %."""
    sim, ratio_p, ratio_d = column_under_gravity()
    assert abs(ratio_p - 1.0) < 0.12, ratio_p
    assert abs(ratio_d - 1.0) < 0.20, ratio_d
    assert sim.particles.x[sim.solid.view(bool), 1].min() > 0.0  # the wall holds it


def melt_on_solid(*extra_boxes):
    """An 8 x 4 solid with a 4 x 2 block of melt at 1000 K on it (below the solidus: it
    freezes at the first PhaseChangeStep), plus ``extra_boxes``; the Simulation."""
    boxes = [solid_box(8, 4),
             {"kind": "fluid", "lower": [2 * DX, 4 * DX], "upper": [6 * DX, 6 * DX],
              "temperature": 1000.0}, *extra_boxes]
    sc = scene(boxes, {"fluid": True, "phase_change": True},
               fluid={"c0": 50.0, "rho0": IRON.rho_s})
    return Simulation.from_scene(sc)


def test_solidified_particles_start_stress_free():
    """Melt particles whose enthalpy is below the solidus become solid at the first
    PhaseChangeStep: in ``solid``, out of ``mobile``, with their current density and
    temperature as the stress-free state (so their elastic pressure starts at zero)."""
    sim = melt_on_solid()
    p = sim.particles
    was_fluid = p.phase == P.PHASE_LIQUID
    assert was_fluid.sum() == 8 and np.all(sim.rho_free[was_fluid] == 0.0)
    p.rho[was_fluid] *= 0.99  # a melt density other than the solid's
    sim.refresh()
    ids = np.arange(p.n)
    sim.add_permute_listener(lambda order: ids.__setitem__(slice(None), ids[order]))
    PhaseChangeStep(sim)(sim)
    new = np.isin(ids, np.flatnonzero(was_fluid))
    assert np.all(p.phase[new] == P.PHASE_SOLID)
    assert np.all(sim.solid[new] == 1) and np.all(sim.mobile[new] == 0)
    assert np.array_equal(sim.rho_free[new], p.rho[new])
    assert np.array_equal(sim.T_free[new], p.T[new]) and np.all(sim.S[new] == 0.0)
    sim.step()
    assert np.all(np.isfinite(p.p)) and np.max(np.abs(p.p[new])) < 1e-3 * sim.K
