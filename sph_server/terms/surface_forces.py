"""Forces on the melt's surface: recoil pressure (paper §2.2) and surface tension (§2).

* kind ``recoil``: ``chen_wang_increment`` (Δt-consistent Q_s) or ``chen_wang_eq4`` (the
  paper's eq. 4 as written) — ``sph_server.surface.recoil_pressure.RecoilPressure`` (eqs. 2–5, [CW]);
  ``none``.
* kind ``surface_tension``: ``csf`` (CSF curvature force with σ(T) [Brackbill92, Morris00]),
  ``csf_marangoni`` (with the thermocapillary force along the surface, summed in the same
  pair loop) — ``sph_server.surface.surface_tension.SurfaceTensionCSF``; ``none``.
"""

from __future__ import annotations

import math

from sph_server.surface.recoil_pressure import RecoilPressure
from sph_server.surface.surface_tension import SurfaceTensionCSF
from sph_server.terms import Field, TermBase, term


class Recoil(RecoilPressure, TermBase):
    """Recoil pressure of the evaporating surface (module docstring)."""

    kind = "recoil"
    reads_temperature = True
    fields = (Field("p_recoil", "(n,)", "Pa"), Field("p_evap", "(n,)", "Pa"),
              Field("T_surface", "(n,)", "K"))

    def __init__(self, scene, sim):
        from sph_server.base.scene_sections import CouplingConfig

        ph = scene.physics
        cfg = scene.sections.get("coupling") or CouplingConfig()
        laser = scene.sections.get("laser")
        self.method = "chen_wang_" + ph.recoil_mode
        RecoilPressure.__init__(self, sim.materials, sim.params_table, ph.ambient_pressure,
                                math.radians(cfg.cone_angle_deg), ph.recoil_mode,
                                area=ph.recoil_area, reach_m=ph.recoil_reach_m,
                                spot_radius_m=laser.spot_diameter_m / 2 if laser is not None else None)
        self._resize(sim.particles.n)

    def add_rates(self, sim, r):
        RecoilPressure.add_rates(self, sim, r.a, r.dh)


for _mode in ("increment", "eq4"):
    term("recoil", "chen_wang_" + _mode)(Recoil)
term("recoil", "none")(lambda scene, sim: None)


class SurfaceTension(SurfaceTensionCSF, TermBase):
    """CSF surface tension, with or without Marangoni (module docstring)."""

    kind = "surface_tension"
    reads_temperature = True
    fields = (Field("normal", "(n, dim)", "1/m"), Field("kappa", "(n,)", "1/m"))

    def __init__(self, scene, sim):
        mat = sim.materials[0]
        marangoni = scene.physics.marangoni
        self.method = "csf_marangoni" if marangoni else "csf"
        SurfaceTensionCSF.__init__(self, mat.sigma_m, mat.dsigma_dT, mat.T_solidus,
                                   marangoni=marangoni)

    def add_rates(self, sim, r):
        r.a += self.compute(sim)

    def replay_rates(self, sim, r):
        """The last acceleration again (it reads neither the heat sources nor dh: x, m, rho,
        T and the liquid mask, all as at that evaluation when only the sources changed)."""
        if self.accel.shape == r.a.shape:
            r.a += self.accel
        else:
            r.a += self.compute(sim)

    def dt_limits(self, sim):
        return {self.name: float(self.dt_limit(sim))}


for _method in ("csf", "csf_marangoni"):
    term("surface_tension", _method)(SurfaceTension)
term("surface_tension", "none")(lambda scene, sim: None)
