"""Drops thrown clear of the plate are not part of the surface sent to the ray tracer.

A Delaunay height field (paper §4.3) over a drop hovering above the keyhole mouth would tent
over the mouth: the tracer would see a closed keyhole and the axial depth would read 0.
``CoupledRun.surface`` keeps only particles connected to the plate through the neighbour
list (``CoupledRun._attached``).
"""

from __future__ import annotations

import numpy as np

from sph_server.run.runner import CoupledRun
from sph_server.base.scene import scene_from_dict
from tests.stiff.test_extreme_cases import plate_doc

DX = 20e-6


def _run(tmp_path):
    doc = plate_doc(power=3000.0, spot=1e-4, dx=DX, end=1e-6, interval=1e-6, nx=6, nz=3)
    return CoupledRun(scene_from_dict(doc, str(tmp_path / "plate.toml")), tmp_path / "out")


def test_a_drop_above_the_axis_is_not_surface(tmp_path):
    run = _run(tmp_path)
    sim = run.sim
    p = sim.particles
    r = np.hypot(p.x[:, 0], p.x[:, 1])
    # dig a crater of 2 layers under the axis and put two of its particles 10 dx up as a drop
    crater = np.flatnonzero((r < 2.5 * DX) & (p.x[:, 2] > -2.0 * DX) & (p.kind == 0))
    assert crater.size >= 8
    drop = crater[:2]
    p.x[drop] = [[0.0, 0.0, 10 * DX], [0.6 * DX, 0.0, 10 * DX]]
    gone = np.zeros(p.n, dtype=bool)
    gone[crater[2:]] = True
    sim.delete_particles(gone)
    sim.refresh()
    sim.refresh_neighbours()
    att = run._attached()
    assert att.sum() == p.n - 2  # the two drop particles are a component of their own
    assert not att[p.x[:, 2] > 5 * DX].any()
    tri, _, _ = run.surface(0.0)
    assert len(tri) > 0
    assert tri[..., 2].max() < 0.5 * DX  # no vertex on the drop
    # the crater is seen: the axial depth is the crater floor, 2 layers down
    m = run._measure(tri, run.beam_at(0.0), 0.0)
    assert abs(m["depth_m"] - 2 * DX) < 0.5 * DX, m


def test_one_piece_plate_is_all_attached(tmp_path):
    run = _run(tmp_path)
    assert run._attached().all()
