"""A melt particle that freezes closer than dx to the elastic solid starts stress free and
stays so but for its thermal strain (quiet activation,
``sph_server.solid.elastic_solid.activate_reference_spacing``).

The case: a stress-free 8 x 6 iron block (2D, plane stress) and one melt particle beside its
side face, q dx from the nearest solid particle (the tiny weld's frozen melt sits at
0.65-0.76 dx, ``docs/results.md``). It freezes, then cools by dT. Its thermal strain
-alpha dT is all that loads it, and no part of the solid can carry more than the fully
constrained thermal stress ``dim K alpha dT`` (the pressure of a particle held at its size as
it cools) — the reference of the tolerances. With the artificial stress's reference spacing
left at dx the pair starts at ``eps f^4 = 2.1 > 1`` and the particle's tension runs away:
-2.6 GPa = 15 dim K alpha dT (measured on the code before the fix).
"""

from __future__ import annotations

import numpy as np
import pytest

from sph_server.base import particles as P
from sph_server.base.kernels import kernel_w
from sph_server.heat.phase_change import PhaseChangeStep
from sph_server.solver.simulation import Simulation
from tests.physics.test_elastic_in_simulation import DX, IRON, one_thread, scene, solid_box  # noqa: F401


def frozen_beside_block(q, nx=8, ny=6):
    """The block and the particle frozen at q DX from its side face; returns the simulation,
    the row-id map (kept through reorderings) and the frozen particle's original row."""
    boxes = [solid_box(nx, ny),
             {"kind": "fluid", "lower": [nx * DX, 2 * DX], "upper": [(nx + 1) * DX, 3 * DX],
              "temperature": 1000.0}]
    sim = Simulation.from_scene(scene(boxes, {"fluid": True, "phase_change": True},
                                      fluid={"c0": 50.0, "rho0": IRON.rho_s}))
    p = sim.particles
    (melt,) = np.flatnonzero(p.phase == P.PHASE_LIQUID)
    p.x[melt, 0] = (nx - 0.5 + q) * DX  # the block's outer column is at (nx - 0.5) DX
    p.v[:] = 0.0
    sim.refresh()
    ids = np.arange(p.n)
    sim.add_permute_listener(lambda order: ids.__setitem__(slice(None), ids[order]))
    PhaseChangeStep(sim)(sim)  # 1000 K is below the solidus: it freezes
    sim.refresh_neighbours()  # the activation waits for a fresh neighbour list
    return sim, ids, melt


@pytest.mark.validation
def test_melt_frozen_closer_than_dx_starts_and_stays_stress_free():
    """Frozen at 0.7 DX: its reference is W(0.7 DX) (the lattice keeps W(DX) exactly), it
    stays at p = S = 0 through a step without cooling, and cooled by 50 K (5 wave transits,
    then 5 ramps of ringing) its pressure and deviatoric stress, and those of the whole
    block, stay below the fully constrained thermal stress 2 K alpha dT at every sample
    (measured: at most 0.28 of it; 0.27 for a particle frozen at DX; 15 times it before
    the fix)."""
    q, dT = 0.7, 50.0
    sim, ids, melt = frozen_beside_block(q)
    p = sim.particles
    row = lambda: int(np.flatnonzero(ids == melt)[0])  # noqa: E731
    i = row()
    assert p.phase[i] == P.PHASE_SOLID and sim.solid[i] == 1
    lattice = sim.solid.view(bool).copy()
    lattice[i] = False
    assert np.all(sim.w_ref[lattice] == sim.w_dp)
    w_q = kernel_w(q * DX, sim.h, sim.w_norm, sim.kernel)
    assert abs(sim.w_ref[i] / w_q - 1.0) < 1e-9
    ref = 2 * sim.K * IRON.alpha_lin * dT  # dim K alpha dT, 2D plane stress
    sim.step()
    i = row()
    assert abs(p.p[i]) < 1e-9 * ref and np.max(np.abs(sim.S[i])) < 1e-9 * ref
    ramp = 5 * 8 * DX / sim.c_solid
    q_src = np.zeros(p.n)
    q_src[i] = -IRON.c_s * dT / ramp
    sim.set_heat_source(q_src)
    T0 = p.T[i]
    worst_p = worst_S = worst_block = 0.0
    for k in range(1, 41):
        if k == 9:
            sim.set_heat_source(np.zeros(p.n))
        sim.advance_to(sim.t + ramp / 8 if k < 9 else sim.t + 9 * ramp / 32)
        i = row()
        s = sim.solid.view(bool)
        worst_p = max(worst_p, abs(p.p[i]))
        worst_S = max(worst_S, np.max(np.abs(sim.S[i])))
        worst_block = max(worst_block, np.max(np.abs(p.p[s])), np.max(np.abs(sim.S[s])))
    assert abs(p.T[i] - (T0 - dT)) < 0.01 * dT
    assert sim.stats.rejected_steps == 0
    assert worst_p < ref and worst_S < ref and worst_block < ref, (worst_p / ref, worst_S / ref,
                                                                   worst_block / ref)


def test_resume_keeps_the_activated_reference_spacing():
    """The reference spacing of a particle frozen at 0.6 DX is in the checkpoint (only then:
    a solid that never froze closer than DX writes the earlier format) and a resumed run
    goes on bit for bit."""
    sim, ids, melt = frozen_beside_block(0.6)
    p = sim.particles
    q_src = np.zeros(p.n)
    q_src[int(np.flatnonzero(ids == melt)[0])] = -IRON.c_s * 1e9  # cools it: it is in tension
    sim.set_heat_source(q_src)
    for _ in range(10):
        sim.step()
    state = {k: np.copy(v) for k, v in sim.state().items()}
    assert "solid_w_ref" in state and np.sum(state["solid_w_ref"] != sim.w_dp) == 1
    stats = sim.stats.as_dict()
    for _ in range(30):
        sim.step()
    resumed = Simulation.from_state(sim.scene, state, stats)
    for _ in range(30):
        resumed.step()
    a, b = sim.state(), resumed.state()
    assert a.keys() == b.keys()
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    plain = Simulation.from_scene(scene([solid_box(3, 3)]))
    assert "solid_w_ref" not in plain.state() and "solid_S" in plain.state()
