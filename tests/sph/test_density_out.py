"""Particles whose density leaves ``[fluid] density_limits`` are taken out and booked
(``sph_server.heat.ejection.EjectionLimit``; DualSPHysics' RhopOutMin/RhopOutMax)."""

from pathlib import Path

import numpy as np
import pytest

from sph_server.base.scene import load_scene, scene_from_dict
from sph_server.heat.ejection import EjectionLimit
from sph_server.run.summary import total_enthalpy
from sph_server.solver.simulation import Simulation

ROOT = Path(__file__).resolve().parents[2]


def _pool(limits=None):
    fluid = {"rho0": 1000.0, "c0": 20.0}
    if limits is not None:
        fluid["density_limits"] = limits
    dx = 0.01
    return scene_from_dict({
        "name": "pool", "dim": 2, "end_time": 1.0, "fluid": fluid, "solver": {"dx": dx},
        "box": [{"kind": "fluid", "lower": [0, 0], "upper": [0.1, 0.05]},
                {"kind": "wall", "lower": [-3 * dx, -3 * dx], "upper": [0.1 + 3 * dx, 0.0]}],
    })


def test_particles_outside_the_density_range_are_taken_out_and_booked():
    sim = Simulation.from_scene(_pool())
    p = sim.particles
    moving = np.flatnonzero(sim.moving[:p.n] != 0)
    assert moving.size > 10
    lo_i, hi_i, near_i, neg_i = moving[:4]
    p.rho[lo_i] = 0.69 * sim.rho0    # torn: below 0.7 rho0
    p.rho[hi_i] = 1.31 * sim.rho0    # crushed: above 1.3 rho0
    p.rho[near_i] = 0.71 * sim.rho0  # inside: stays
    p.rho[neg_i] = -75.0             # what the continuity equation reached in the weld
    out_m = p.m[[lo_i, hi_i, neg_i]].sum()
    out_E = (p.m[[lo_i, hi_i, neg_i]] * p.h[[lo_i, hi_i, neg_i]]).sum()
    n0, E0 = p.n, total_enthalpy(sim)
    lo, hi = np.full(2, -1.0), np.full(2, 1.0)  # a box that holds every particle
    lim = EjectionLimit(lo, hi, margin=0.0, rho_lo=0.7 * sim.rho0, rho_hi=1.3 * sim.rho0)
    assert lim(sim) == 3
    assert sim.particles.n == n0 - 3
    assert lim.density_out_count == 3 and lim.ejected_count == 3
    assert lim.ejected_mass == pytest.approx(out_m, rel=1e-15)
    # the energy book: what is left plus what was booked is what there was
    assert total_enthalpy(sim) + lim.ejected_energy == pytest.approx(E0, rel=1e-13)
    rho = sim.particles.rho[sim.moving[:sim.particles.n] != 0]
    assert rho.min() >= 0.7 * sim.rho0 and rho.max() <= 1.3 * sim.rho0
    assert lim(sim) == 0  # nothing more to take


def test_wall_particles_are_never_taken_out_for_their_density():
    sim = Simulation.from_scene(_pool())
    p = sim.particles
    wall = np.flatnonzero(sim.moving[:p.n] == 0)
    p.rho[wall[0]] = 0.1 * sim.rho0
    lim = EjectionLimit(np.full(2, -1.0), np.full(2, 1.0), margin=0.0,
                        rho_lo=0.7 * sim.rho0, rho_hi=1.3 * sim.rho0)
    assert lim(sim) == 0


def test_the_weld_term_takes_its_limits_from_the_scene(tmp_path):
    scene = load_scene(ROOT / "tests/data/tiny_spot_weld.toml")
    sim = Simulation.from_scene(scene)
    ej = sim.term("ejection")
    assert ej.limit.rho_lo == pytest.approx(0.7 * sim.rho0)
    assert ej.limit.rho_hi == pytest.approx(1.3 * sim.rho0)
    text = (ROOT / "tests/data/tiny_spot_weld.toml").read_text()
    assert "[fluid]\n" in text
    path = tmp_path / "wide.toml"
    path.write_text(text.replace("[fluid]\n", "[fluid]\ndensity_limits = [0.25, 4.0]\n", 1))
    sim = Simulation.from_scene(load_scene(path))
    assert sim.term("ejection").limit.rho_lo == pytest.approx(0.25 * sim.rho0)
    assert sim.term("ejection").totals()[3] == 0


@pytest.mark.parametrize("value, words", [
    ("[0.5]", "must be [lo, hi]"), ("[1.2, 2.0]", "0 <= lo < 1 < hi"),
    ("[0.5, 0.9]", "0 <= lo < 1 < hi"), ("[-0.1, 2.0]", "0 <= lo < 1 < hi"),
    ("[0.5, inf]", "finite"), ('"wide"', "must be a list")])
def test_bad_density_limits_are_refused_by_name(tmp_path, value, words):
    text = (ROOT / "tests/data/tiny_spot_weld.toml").read_text()
    path = tmp_path / "bad.toml"
    path.write_text(text.replace("[fluid]\n", f"[fluid]\ndensity_limits = {value}\n", 1))
    with pytest.raises(Exception, match="fluid.density_limits") as info:
        load_scene(path)
    assert words in str(info.value)
