"""The recoil term's per-particle outputs (``p_recoil``, ``p_evap``, ``T_surface``) survive the
step into the frames (``sph_server.run.loop`` ``_extra_fields``), with and without symmetry
planes: after a step Σ_j p_recoil_j dx² over the real rows is the total force Σ_i F_i of the
last evaluation (``RecoilPressure.last_force_N``), and p_evap A sums to it too."""

import numpy as np
import pytest

from sph_server.base.materials import load_material
from sph_server.base.scene import scene_from_dict
from sph_server.heat.enthalpy import H_EV0, thermo_params_table
from sph_server.solver.simulation import Simulation
from sph_server.terms import Rates

Q_EV = 3e9        # W/m² absorbed by the evaporating top layer
REGION = 3.0e-4   # side of the heated square, m


def _pool(dx, lower, upper, symmetry=None):
    """A liquid pool at 3000 K, 3 dx deep on a wall; its top layer within the central square
    starts at h_ev0 and is heated with Q_EV dx² per particle (``q_source``)."""
    phys = {"fluid": True, "heat_conduction": True, "gravity": False, "phase_change": True,
            "recoil": True}
    doc = {"name": "flat", "dim": 3, "end_time": 1e-3, "material": "iron", "physics": phys,
           "fluid": {"c0": 150.0, "rho0": 7874.0}, "solver": {"dx": dx},
           "box": [{"kind": "fluid", "lower": [lower, lower, -3 * dx], "upper": [upper, upper, 0.0],
                    "temperature": 3000.0},
                   {"kind": "wall", "lower": [lower, lower, -6 * dx], "upper": [upper, upper, -3 * dx]}]}
    if symmetry:
        doc["domain"] = {"symmetry": symmetry}
    sim = Simulation.from_scene(scene_from_dict(doc, "flat"))
    thermo = thermo_params_table([load_material("iron")])
    p = sim.particles
    top = (p.x[:, 2] > -dx) & np.all(np.abs(p.x[:, :2]) < REGION / 2, axis=1)
    p.h[top] = thermo[0, H_EV0]
    p.q_source[top] = Q_EV * dx * dx / p.m[top]
    sim.refresh_neighbours()
    sim.refresh_masks()
    return sim


def _evaluate(sim):
    """One evaluation of the recoil term as a step makes it (on the rows with the symmetry
    ghosts), then the after-step hook on the real rows, as ``Simulation.advance`` calls it."""
    term = sim.term("recoil")
    real = sim.particles
    if sim.ghosts is not None:
        sim.particles = sim.with_ghosts()
    p = sim.particles
    dh = p.q_source.copy()
    a = np.zeros((p.n, 3))
    term.add_rates(sim, Rates(a, np.zeros(p.n), dh, np.zeros((0, 0, 0))))
    sim.particles = real
    term.after_step(sim)
    return term


@pytest.mark.parametrize("symmetry", [None, ["x", "y"]])
def test_recoil_fields_after_a_step(symmetry):
    dx, L = 50e-6, 4e-4
    sim = _pool(dx, 0.0 if symmetry else -L, L, symmetry)
    term = _evaluate(sim)
    n = sim.particles.n   # real rows after the step
    assert term.last_force_N > 0.0
    p_recoil = term.p_recoil[:n]
    p_evap = term.p_evap[:n]
    assert np.count_nonzero(p_recoil) >= 9
    np.testing.assert_allclose(p_recoil.sum() * dx * dx, term.last_force_N, rtol=1e-9)
    np.testing.assert_allclose(p_evap.sum() * dx * dx, term.last_force_N, rtol=1e-9)
    Ts = term.T_surface[:n]
    assert np.all((Ts[p_evap > 0] > 3134.0) & (Ts[p_evap > 0] < 4000.0))
