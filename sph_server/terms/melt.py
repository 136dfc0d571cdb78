"""After-step physics of the melt and the heating limit (paper §2.1).

* kind ``phase_change``: ``enthalpy`` (evaporation by deletion once a particle has taken up
  all of H_v, the paper's §2.1 as written) or ``enthalpy_mass_flux`` (``[physics]
  evaporation = "mass_flux"``: the vapour mass leaves every particle in the evaporation
  range after each step) — T, phase and transitions from the enthalpy after every step,
  with the evaporated mass and energy booked (``sph_server.heat.phase_change.PhaseChangeStep``,
  ``sph_server.heat.phase_change``); ``none``.
* kind ``ejection``: ``bounding_box`` — spatter beyond the scene's boxes (widened by 20 dx)
  is deleted and its mass and enthalpy booked (``sph_server.heat.ejection.EjectionLimit``);
  on in exchange-window runs with a melt; ``none``.
* kind ``heating_limit``: ``latent_fraction`` — dt ≤ f · min(H_f, 100 K c_s) / |dh/dt|max
  (``sph_server.heat.phase_change.HeatingLimit``), on with a laser or phase change; ``none``.
"""

from __future__ import annotations

import numpy as np

from sph_server.heat.ejection import EjectionLimit
from sph_server.heat.phase_change import HeatingLimit, PhaseChangeStep
from sph_server.base.symmetry import plane_axes
from sph_server.terms import TermBase, term


class PhaseChange(TermBase):
    """Phase transitions and evaporation after every step (module docstring)."""

    kind = "phase_change"
    name = "phase_change"

    def __init__(self, scene, sim):
        self.method = "enthalpy_mass_flux" if scene.physics.evaporation == "mass_flux" else "enthalpy"
        self.step = PhaseChangeStep(sim, scene.physics.evaporation)

    def after_step(self, sim):
        self.step(sim)

    def totals(self) -> list:
        """[evaporated mass kg, energy J, deleted count] (simulated part)."""
        s = self.step
        return [s.evaporated_mass, s.evaporated_energy, s.evaporated_count]

    def restore(self, totals):
        s = self.step
        s.evaporated_mass, s.evaporated_energy, s.evaporated_count = totals[:3]


for _method in ("enthalpy", "enthalpy_mass_flux"):
    term("phase_change", _method)(PhaseChange)
term("phase_change", "none")(lambda scene, sim: None)


def box_bounds(scene, all_boxes=False):
    """Bounding box (lower (dim,), upper (dim,) m) of the scene's boxes (without walls unless
    ``all_boxes``, when there are others), mirrored across the symmetry planes."""
    boxes = list(scene.boxes)
    if not all_boxes:
        boxes = [b for b in boxes if b.kind != "wall"] or boxes
    lo = np.min([b.lower for b in boxes], axis=0)
    hi = np.max([b.upper for b in boxes], axis=0)
    dom = scene.sections.get("domain")
    for a in plane_axes(tuple(dom.symmetry) if dom is not None else ()):
        lo[a] = -hi[a]  # the full body: the boxes and their mirror images
    return lo, hi


@term("ejection", "bounding_box")
class Ejection(TermBase):
    """Deletes and books the spatter that left the scene's region (module docstring)."""

    name = "ejection"

    def __init__(self, scene, sim):
        lo, hi = box_bounds(scene, all_boxes=True)
        f_lo, f_hi = scene.fluid.density_limits
        self.limit = EjectionLimit(lo, hi, margin=20 * sim.dx,
                                   rho_lo=f_lo * sim.rho0, rho_hi=f_hi * sim.rho0)

    def after_step(self, sim):
        self.limit(sim)

    def totals(self) -> list:
        """[ejected mass kg, energy J, count, taken out for their density] (simulated part)."""
        e = self.limit
        return [e.ejected_mass, e.ejected_energy, e.ejected_count, e.density_out_count]

    def restore(self, totals):
        e = self.limit
        e.ejected_mass, e.ejected_energy, e.ejected_count = totals[:3]
        e.density_out_count = int(totals[3]) if len(totals) > 3 else 0  # older checkpoints: 3


term("ejection", "none")(lambda scene, sim: None)


@term("heating_limit", "latent_fraction")
class LatentHeatingLimit(HeatingLimit, TermBase):
    """The ``heating`` time-step limit (``sph_server.heat.phase_change.HeatingLimit``)."""

    def __init__(self, scene, sim):
        ph = scene.physics
        HeatingLimit.__init__(self, sim.params_table, scene.solver.heating_fraction,
                              evaporation=ph.evaporation if ph.phase_change else "enthalpy")

    def add_rates(self, sim, r):
        return None

    def dt_limits(self, sim):
        return {self.name: float(self.dt_limit(sim))}


term("heating_limit", "none")(lambda scene, sim: None)
