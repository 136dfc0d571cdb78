"""`[physics] surface_tension = true` wires the CSF term into a run (sph_server.run.runner)."""

import numpy as np

from sph_server.run.runner import CoupledRun
from sph_server.base.scene import scene_from_dict
from sph_server.surface.surface_tension import SurfaceTensionCSF

DX = 2e-5


def _corner_speed_inward(tmp_path, on):
    doc = {"name": "square_drop", "dim": 2, "end_time": 2e-6, "material": "iron",
           "physics": {"fluid": True, "heat_conduction": True, "gravity": False,
                       "surface_tension": on, "marangoni": False},
           "fluid": {"c0": 50.0, "rho0": 7035.0}, "solver": {"dx": DX}, "output": {"vtk": False},
           "box": [{"kind": "fluid", "lower": [0.0, 0.0], "upper": [20 * DX, 20 * DX],
                    "temperature": 2000.0}]}
    run = CoupledRun(scene_from_dict(doc, "square_drop"), tmp_path / str(on))
    assert any(isinstance(t, SurfaceTensionCSF) for t in run.sim.terms) == on
    summary = run.run(None)
    p = run.sim.particles
    centre = p.x.mean(axis=0)
    r = p.x - centre
    corner = np.argsort(-np.abs(r[:, 0]) - np.abs(r[:, 1]))[:4]  # the four corners
    assert np.isfinite(p.x).all() and summary["steps"] > 0
    return -np.einsum("ij,ij->i", p.v[corner], r[corner]) / np.linalg.norm(r[corner], axis=1)


def test_square_drop_corners_are_pulled_in(tmp_path):
    with_st = _corner_speed_inward(tmp_path, True)
    without = _corner_speed_inward(tmp_path, False)
    # curvature is largest at the corners: they move towards the centre, and only because
    # of the surface-tension term
    assert np.all(with_st > 0)
    assert np.max(np.abs(without)) < 0.2 * np.min(with_st)
