"""Recoil pressure as a force (sph_server.recoil_force) against the contract surface_state."""

import numpy as np
import pytest

from sph_server.enthalpy import H_EV0, H_V, thermo_params_table
from sph_server.materials import load_material
from sph_server.recoil import surface_state
from sph_server.recoil_force import RecoilPressure
from sph_server.scene import scene_from_dict
from sph_server.simulation import Simulation

DX = 25e-6


def _pool(mode):
    doc = {"name": "pool", "dim": 3, "end_time": 1e-3, "material": "iron",
           "physics": {"fluid": True, "heat_conduction": True, "gravity": False,
                       "phase_change": True, "recoil": True, "recoil_mode": mode},
           "fluid": {"c0": 150.0}, "solver": {"dx": DX},
           "box": [{"kind": "fluid", "lower": [0, 0, 0], "upper": [8 * DX, 8 * DX, 6 * DX],
                    "temperature": 3000.0},
                   {"kind": "wall", "lower": [0, 0, -3 * DX], "upper": [8 * DX, 8 * DX, 0]}]}
    sim = Simulation.from_scene(scene_from_dict(doc, "pool"))
    sim.refresh_neighbours()
    return sim


@pytest.mark.parametrize("mode", ["eq4", "increment"])
def test_recoil_pushes_the_top_layer_down_with_p_s_times_area(mode):
    sim = _pool(mode)
    p = sim.particles
    mat = load_material("iron")
    thermo = thermo_params_table([mat])
    top = p.x[:, 2] > 5 * DX
    inner = top & (p.x[:, 0] > 2 * DX) & (p.x[:, 0] < 6 * DX) & (p.x[:, 1] > 2 * DX) & (p.x[:, 1] < 6 * DX)
    excess = 0.01 * thermo[0, H_V]
    p.h[top] = thermo[0, H_EV0] + excess
    p.phase[:] = 1
    sim.refresh_masks()
    term = RecoilPressure([mat], thermo, 101325.0, mode=mode)
    sim.dt = 1e-7
    # eq. 4: the excess enthalpy over the step; rate form: the same power flowing in now
    dh = np.where(top, excess / sim.dt, 0.0)
    a = np.zeros((p.n, 3))
    term.add_rates(sim, a, dh)
    area = DX ** 2
    q = excess * p.m[inner] / sim.dt  # eq. 4 and the rate form agree here
    _, p_ref, conv = surface_state(q, np.full(q.shape, area), mat, 101325.0)
    assert conv.all()
    np.testing.assert_allclose(term.p_recoil[inner], p_ref, rtol=1e-9)
    # pushed into the melt (−z), magnitude p_s A / m on flat parts of the surface
    np.testing.assert_allclose(a[inner, 2], -p_ref * area / p.m[inner], rtol=0.05)
    assert np.all(np.abs(a[inner, :2]) < 0.1 * np.abs(a[inner, 2][:, None]))
    assert np.all(a[~top] == 0.0)  # interior and cooler particles feel nothing


def test_no_recoil_below_the_evaporation_range():
    sim = _pool("increment")
    mat = load_material("iron")
    term = RecoilPressure([mat], thermo_params_table([mat]))
    sim.particles.phase[:] = 1
    sim.refresh_masks()
    sim.dt = 1e-7
    a = np.zeros((sim.particles.n, 3))
    term.add_rates(sim, a, np.full(sim.particles.n, 1e12))
    assert not a.any() and not term.p_recoil.any()


def test_rate_form_does_not_depend_on_the_step_length():
    sim = _pool("increment")
    p = sim.particles
    mat = load_material("iron")
    thermo = thermo_params_table([mat])
    top = p.x[:, 2] > 5 * DX
    p.h[top] = thermo[0, H_EV0] + 0.3 * thermo[0, H_V]
    p.phase[:] = 1
    sim.refresh_masks()
    term = RecoilPressure([mat], thermo)
    dh = np.where(top, 5e10, 0.0)
    out = []
    for dt in (1e-9, 3e-8, 1e-6):
        sim.dt = dt
        a = np.zeros((p.n, 3))
        term.add_rates(sim, a, dh)
        out.append(a.copy())
    assert np.array_equal(out[0], out[1]) and np.array_equal(out[1], out[2]) and out[0].any()
