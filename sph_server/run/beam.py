"""The beam as the run sees it: the plate's original surface, the beam's path, the welcome.

The beam points down (-e_z) from ``[laser] position`` (default: above the middle of the
plate, 1 mm over its top layer of particle centres ``z0``) and moves with ``[laser]
velocity``; the surface is detected within ``coupling.region_radius_m`` (default 1.5 spot
diameters) of its axis.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sph_server.base import particles as P
from sph_server.run.optics_table import read_optics_csv
from sph_server.terms.melt import box_bounds


class BeamPath:
    """Plate bounds, original surface height ``z0`` (m) and, with a laser, the beam's path.

    Parameters
    ----------
    scene : Scene;  sim : Simulation (its particles give z0);  cfg : CouplingConfig;
    z0 : float, m — from a checkpoint (None: measured, unless ``coupling.surface_z`` is set).
    """

    def __init__(self, scene, sim, cfg, z0=None):
        self.scene = scene
        self.laser = scene.sections.get("laser")
        lo, hi = box_bounds(scene)
        self.plate_lo, self.plate_hi = lo, hi
        if cfg.surface_z is not None:
            self.z0 = cfg.surface_z
        elif z0 is not None:
            self.z0 = z0  # from the checkpoint
        else:  # the top layer of particle centres: the flat surface the ray tracer first sees
            p = sim.particles
            movable = p.kind != P.KIND_WALL
            self.z0 = float(p.x[movable, -1].max()) if movable.any() else float(hi[-1])
        if self.laser is None:
            return
        L = self.laser
        self.beam_pos0 = np.array(L.position if L.position is not None
                                  else [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, self.z0 + 1e-3])
        self.beam_vel = np.array(L.velocity if L.velocity is not None else [0.0, 0.0, 0.0])
        self.spot_radius = L.spot_diameter_m / 2
        self.roi = cfg.region_radius_m or 1.5 * L.spot_diameter_m

    def at(self, t) -> dict:
        """The beam state at time t (s), as the SURFACE message carries it."""
        L = self.laser
        b = {"position": (self.beam_pos0 + self.beam_vel * t).tolist(), "direction": [0.0, 0.0, -1.0],
             "power_W": L.power_W, "spot_diameter_m": L.spot_diameter_m, "profile": L.profile,
             "velocity": self.beam_vel.tolist(), "m2": L.m2, "wavelength_m": L.wavelength_m}
        if L.waist_z is not None:
            b["waist_z"] = L.waist_z
        return b


def welcome(scene, materials) -> dict:
    """The session settings sent to every client (optics table or constant)."""
    L = scene.sections["laser"]
    w = {"scene": scene.name, "material": materials[0].name if materials else "",
         "beam": {"profile": L.profile},
         "tracer": {"n_rays": L.n_rays, "max_reflections": L.max_reflections, "seed": L.seed,
                    "reflection": L.reflection, "sampling": L.sampling}}
    if L.absorptivity is not None:
        w["optics"] = {"kind": "constant", "absorptivity": L.absorptivity}
        return w
    name = L.optics or getattr(materials[0], "optics_table", "") or materials[0].name
    w["optics"] = {"kind": "table", "name": Path(name).stem, "polarisation": L.polarisation}
    if name.lower().endswith(".csv"):  # a user table travels with the welcome
        path = Path(name)
        if not path.is_absolute() and scene.path:
            path = Path(scene.path).parent / path
        w["optics_T"], w["optics_n"], w["optics_k"] = read_optics_csv(path)
    return w
