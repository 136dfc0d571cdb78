"""Term-level harness: a particle lattice, one term's ``add_rates``, nothing else.

``lattice(doc)`` builds the particles, masks, thermal fields and neighbour list of a small
scene (``sph_server.solver.simulation.Simulation.from_scene``: the state only — no step is taken);
``rates_of(sim, kind)`` zeroes a set of rate buffers and calls the ``add_rates`` of the one
term of ``kind`` on them, so each term is compared with its analytic value on its own,
without the other terms, the integrator or a run.
"""

from __future__ import annotations

import numpy as np

from sph_server.base.scene import scene_from_dict
from sph_server.solver.simulation import Simulation
from sph_server.terms import Rates


def lattice(doc: dict) -> Simulation:
    """The state of scene ``doc`` (a scene table as a dict) with its neighbour list built."""
    base = {"version": 1, "name": "term_lattice", "end_time": 1.0}
    sim = Simulation.from_scene(scene_from_dict({**base, **doc}, "term_lattice"))
    sim.refresh_neighbours()
    return sim


def set_temperature(sim, T) -> None:
    """Give every particle the temperature ``T (n,) K`` (through its enthalpy)."""
    from sph_server.heat.enthalpy import enthalpy_from_temperature

    p = sim.particles
    par = sim.params_table[0]
    p.h[:] = [enthalpy_from_temperature(float(t), par) for t in T]
    sim.refresh()


def rates_of(sim, kind: str) -> Rates:
    """The rates (a, drho, dh) the one term of ``kind`` adds to zero rates at the current state."""
    term = sim.term(kind)
    assert term is not None, f"the scene has no {kind} term"
    sim._allocate()
    sim._update_masks()
    if sim.has_thermal:
        sim._thermal(sim.particles.h)
    n, dim = sim.particles.n, sim.dim
    r = Rates(np.zeros((n, dim)), np.zeros(n), np.zeros(n) if sim.has_thermal else None,
              np.zeros((0, 0, 0)))
    term.add_rates(sim, r)
    return r


def interior(sim, margin: float) -> np.ndarray:
    """(n,) bool: particles at least ``margin`` (m) inside the bounding box of all particles."""
    x = sim.particles.x
    lo, hi = x.min(axis=0), x.max(axis=0)
    return np.all((x > lo + margin) & (x < hi - margin), axis=1)
