"""The ``neighbour_skin`` time-step limit of the elastic solid (``Simulation._skin_dt``).

A lone solid particle (frozen spatter: no neighbour within many dx) flying fast beside a
resting block: its step must not move it past ``SKIN_STEP_FRACTION * skin``, the half skin
the neighbour list allows, or the substeps' displacement check halves the step each time it
is tried.  Reference: the particle is force free (no neighbour, no gravity), so it moves
``|v| dt`` per step and the limit ``dt = 0.45 skin / |v|`` gives exactly ``0.45 skin``.
Without the limit the melt step is ``solid_substeps`` elastic steps long (``"auto"``: up
to 256) or, single-rate with mass scaling 64, one elastic step ``cfl h / (c_p/8 + |v|)``,
which at 1000 m/s moves it 0.14 h = 0.7 skin.
"""

from __future__ import annotations

import numpy as np
import pytest

from sph_server.solver.simulation import Simulation
from sph_server.solver.step import SKIN_LIMIT_SAFETY, SKIN_STEP_FRACTION

from tests.physics.test_elastic_in_simulation import DX, one_thread, scene, solid_box  # noqa: F401


@pytest.mark.parametrize("substeps, speed", [("auto", 200.0), (1, 1000.0)])
def test_fast_lone_solid_particle_stays_within_half_skin(substeps, speed):
    sim = Simulation.from_scene(scene([solid_box(4, 4), solid_box(1, 1, x0=12 * DX)], {},
                                      solver={"solid_substeps": substeps,
                                              "solid_mass_scaling": 64.0}))
    p = sim.particles
    lone = np.flatnonzero(p.x[:, 0] > 10 * DX)
    assert lone.size == 1
    p.v[lone, 0] = speed
    sim.refresh()
    disp = []
    for _ in range(20):
        x0 = p.x.copy()
        sim.step()
        disp.append(np.max(np.linalg.norm(p.x - x0, axis=1)))
    disp = np.array(disp) / sim.skin
    assert sim.stats.rejected_steps == 0
    # within the check's bound, and the limit is what the formula says (force-free drop)
    assert np.all(disp <= SKIN_STEP_FRACTION), disp
    assert np.allclose(disp, SKIN_LIMIT_SAFETY * SKIN_STEP_FRACTION, rtol=1e-3), disp
    assert np.isclose(p.v[lone[0], 0], speed, rtol=1e-9)
    assert sim.stats.governing.get("neighbour_skin", 0) == sim.stats.steps
