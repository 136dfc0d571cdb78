"""The elastic solid on a wall with ``[physics] solid_support = "contact"`` (frictionless
penalty contact, ``sph_server.solid.elastic_solid.contact_acceleration``) against the
analytic answers of a body on a frictionless support.

* A block heated uniformly on its support expands freely along it: strain alpha dT in every
  row, the one on the wall included, and no stress (the clamp, the default, bonds the bottom
  row to the wall: it stays at 0.81 alpha dT there with 0.56 K alpha dT of stress, so the
  tolerances below fail for it).
* The column under its weight: the same statics as on the clamp (its own shortening, the
  mid-column pressure), standing on the contact's penetration, which the lattice sums give
  (:func:`contact_penetration`).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from sph_server.base.kernels import kernel_dw_over_r, kernel_sigma, kernel_w
from sph_server.solver.simulation import Simulation
from tests.physics.test_elastic_in_simulation import (DX, IRON, column_under_gravity, melt_on_solid,  # noqa: F401
                                                      one_thread, scene, solid_box)


def heated_block_on_support(support, n=10, dT=500.0):
    """An n x n iron block on a three-layer wall, heated by dT through the heat source over
    5 wave transits, then left to ring down to 6 ramps (as the free-expansion test);
    returns the simulation and the block's rows, bottom first (lists of current row ids)."""
    boxes = [solid_box(n, n),
             {"kind": "wall", "lower": [-3 * DX, -3 * DX], "upper": [(n + 3) * DX, 0.0]}]
    sim = Simulation.from_scene(scene(boxes, {"solid_viscosity": 1.0, "solid_support": support}))
    p = sim.particles
    solid0 = sim.solid.view(bool).copy()
    ramp = 5 * n * DX / sim.c_solid
    sim.set_heat_source(np.where(solid0, IRON.c_s * dT / ramp, 0.0))
    sim.advance_to(ramp)
    sim.set_heat_source(np.zeros(p.n))
    sim.advance_to(6 * ramp)
    s = sim.solid.view(bool)
    z = p.x[:, 1]
    row = np.round((z - z[s].min()) / DX).astype(int)
    return sim, [np.flatnonzero(s & (row == k)) for k in range(n)]


@pytest.mark.validation
def test_heated_block_expands_freely_along_a_contact_support():
    """Strain along the support alpha dT within 3 % in the bottom row (on the wall) and in the
    block, vertical strain within 3 %, pressure and deviatoric stress below 2 % of
    K alpha dT (measured: bottom row 1.0074, top row 1.0045, vertical 0.9990, |p| 0.64 %,
    |S| 0.68 %; with the clamp: bottom row 0.81, |p| 34 %, |S| 56 %)."""
    n, dT = 10, 500.0
    sim, rows = heated_block_on_support("contact", n, dT)
    p = sim.particles
    aT = IRON.alpha_lin * dT
    assert sim.stats.rejected_steps == 0
    for k in (0, 1, n // 2, n - 1):
        strain = np.ptp(p.x[rows[k], 0]) / ((n - 1) * DX) - 1.0
        assert abs(strain / aT - 1.0) < 0.03, (k, strain / aT)
    s = sim.solid.view(bool)
    strain_z = np.ptp(p.x[s, 1]) / ((n - 1) * DX) - 1.0
    assert abs(strain_z / aT - 1.0) < 0.03, strain_z / aT
    ref = sim.K * aT
    assert np.max(np.abs(p.p[s])) < 0.02 * ref
    assert np.max(np.abs(sim.S[s])) < 0.02 * ref
    assert p.x[s, 1].min() > 0.0  # on the wall, not through it


def contact_penetration(traction, K, dim, h_over_dx=1.3):
    """Penetration (m) of a lattice face into a flat wall lattice (spacing DX) under the
    normal ``traction`` (Pa), with the contact of ``contact_acceleration``: for a solid
    particle at ``DX - d`` above the wall particle below it (the only one closer than DX),
    ``sigma = rho DX^dim |W'(DX)| d``, and the wall pushes with
    ``m a = 2 sigma (K/rho) DX^dim |sum_w grad W_iw| DX^dim`` (the sum over the wall's three
    layers), which carries ``traction DX^(dim-1)``.  Wendland C2, h = h_over_dx DX."""
    h = h_over_dx * DX
    wn = kernel_sigma(h, dim, 0)
    eps = 1e-9 * DX
    dW = (kernel_w(DX + eps, h, wn, 0) - kernel_w(DX - eps, h, wn, 0)) / (2 * eps)
    grad = 0.0
    for off in itertools.product(range(-3, 4), repeat=dim - 1):
        for k in (1, 2, 3):
            xij = np.array([-o * DX for o in off] + [k * DX])
            r = math.sqrt(xij @ xij)
            if r < 2 * h:
                grad += DX ** dim * kernel_dw_over_r(r, h, wn, 0) * xij[-1]
    stiffness = 2.0 * K * DX ** dim * abs(dW) * abs(grad) * DX  # traction per penetration, Pa/m
    return traction / stiffness


@pytest.mark.validation
def test_column_stands_on_a_contact_support():
    """The 6 x 16 column of ``test_column_on_wall_under_its_weight`` on the contact support,
    averaged over 24 quarter-wave periods (the contact's compliance lengthens the column's
    period, and over 8 the average still carries 3 % of the ringing): the mid-column
    pressure (12 %) and the column's own shortening, top minus bottom row (20 %), against
    the same statics as on the clamp; the bottom row's time-averaged penetration into the
    wall within 25 % of :func:`contact_penetration` under the column's weight rho g H
    (4.9 DX sigma/K in 2D: the contact is softer than the solid).  Measured: 1.093, 1.115,
    0.984 (the clamp over 24 periods: 1.086, 1.119)."""
    rec = {}
    sim, ratio_p, ratio_d = column_under_gravity(support="contact", record=rec, periods=24)
    H, g, rho, E = 16 * DX, rec["g"], IRON.rho_s, IRON.E
    top = (H - 0.5 * DX) - ratio_d * rho * g * H ** 2 / (2 * E)  # time-averaged top row
    own = (H - DX) - (top - rec["bottom_z"])
    ratio_own = own / (rho * g * H * (H - DX) / (2 * E))
    penetration = 0.5 * DX - rec["bottom_z"]
    ratio_pen = penetration / contact_penetration(rho * g * H, sim.K, 2)
    assert abs(ratio_p - 1.0) < 0.12, ratio_p
    assert abs(ratio_own - 1.0) < 0.20, ratio_own
    assert abs(ratio_pen - 1.0) < 0.25, ratio_pen
    assert sim.particles.x[sim.solid.view(bool), 1].min() > -0.5 * DX  # it stands on the wall


def test_solidified_particles_move_with_the_solid_they_join():
    """Melt sliding over a moving solid at 3 m/s freezes (its enthalpy below the solidus at
    the first PhaseChangeStep): the frozen particles next to the solid take its velocity
    (0.5 m/s, ``join_solid_velocity``), a lone frozen drop far from it keeps its own."""
    from sph_server.base import particles as P
    from sph_server.heat.phase_change import PhaseChangeStep

    sim = melt_on_solid({"kind": "fluid", "lower": [2 * DX, 12 * DX], "upper": [3 * DX, 13 * DX],
                         "temperature": 1000.0})
    p = sim.particles
    was_fluid = p.phase == P.PHASE_LIQUID
    drop = was_fluid & (p.x[:, 1] > 10 * DX)
    assert was_fluid.sum() == 9 and drop.sum() == 1
    p.v[:] = 0.0
    p.v[sim.solid.view(bool), 0] = 0.5
    p.v[was_fluid, 0] = 3.0
    sim.refresh()
    ids = np.arange(p.n)
    sim.add_permute_listener(lambda order: ids.__setitem__(slice(None), ids[order]))
    PhaseChangeStep(sim)(sim)
    sim.refresh_neighbours()  # (refresh() dropped the list: the join waits for a fresh one)
    frozen = np.isin(ids, np.flatnonzero(was_fluid & ~drop))
    lone = np.isin(ids, np.flatnonzero(drop))
    assert np.all(p.phase[frozen | lone] == P.PHASE_SOLID) and np.all(sim.solid[frozen] == 1)
    assert np.allclose(p.v[frozen, 0], 0.5, rtol=1e-12) and np.all(p.v[frozen, 1] == 0.0)
    assert np.all(p.v[lone, 0] == 3.0)


def test_solid_support_key_is_validated():
    from sph_server.base.scene import SceneError

    with pytest.raises(SceneError, match=r"solid_support.*must be 'clamp' or 'contact', got 'glue'"):
        scene([solid_box(3, 3)], {"solid_support": "glue"})
    assert scene([solid_box(3, 3)]).physics.solid_support == "clamp"
