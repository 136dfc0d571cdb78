"""A scene's boxes as particles: the cell-centred lattice, densities (hydrostatic where asked),
kinds, phases, temperatures and thermal boundaries; the scene's material and its thermo table.
"""

from __future__ import annotations

import math

import numpy as np

from sph_server.base import particles as P
from sph_server.fluid.wcsph import tait_density


def scene_materials(scene):
    """Materials and their thermo params table (None when the scene has no material)."""
    if scene.material is None:
        return (), None
    from sph_server.heat.enthalpy import thermo_params_table
    from sph_server.base.materials import load_material

    mat = load_material(scene.material_path())
    return (mat,), thermo_params_table([mat])


def lattice_points(lower, upper, dx):
    """Cell-centred lattice (k, dim) m of spacing dx filling the box [lower, upper)."""
    axes = []
    for lo, hi in zip(lower, upper):
        n = int(math.floor((hi - lo) / dx + 1e-6))
        axes.append(lo + (np.arange(n) + 0.5) * dx)
    grids = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.reshape(-1) for g in grids], axis=1)


def particles_from_scene(scene, materials, params_table):
    """The particles of the scene's boxes (lattice, kind, phase, density, temperature, heat_bc)."""
    dim, dx = scene.dim, scene.solver.dx
    mat = materials[0] if materials else None
    fl = scene.fluid
    rho0 = fl.rho0 if fl.rho0 is not None else (mat.rho_l if mat else 1.0)
    gamma = fl.gamma
    B = rho0 * fl.c0 ** 2 / gamma if fl.c0 else 0.0
    parts = P.Particles(dim, 0)
    vol = dx ** dim
    if params_table is not None:
        from sph_server.heat.enthalpy import enthalpy_from_temperature
    heat_code = {"free": P.HEAT_FREE, "fixed": P.HEAT_FIXED, "adiabatic": P.HEAT_ADIABATIC}
    chunks = []
    for ib, box in enumerate(scene.boxes):
        x = lattice_points(box.lower, box.upper, dx)
        if box.cut_lower is not None:
            inside = np.all((x >= np.array(box.cut_lower)) & (x < np.array(box.cut_upper)), axis=1)
            x = x[~inside]
        if x.shape[0] == 0:
            raise ValueError(f"{scene.path}: box[{ib}] holds no particle at dx = {dx}")
        if box.kind == "fluid":
            rho_b = box.density if box.density is not None else rho0
            if box.hydrostatic:
                if B <= 0:
                    raise ValueError(f"{scene.path}: box[{ib}].hydrostatic needs fluid.c0")
                depth = box.upper[-1] - x[:, -1]
                g = fl.g if scene.physics.gravity else 0.0
                rho = np.array([tait_density(rho0 * g * d + fl.background_pressure, rho0, B,
                                             gamma, fl.background_pressure) for d in depth])
            else:
                rho = np.full(x.shape[0], rho_b)
            kind, phase = P.KIND_MATTER, P.PHASE_LIQUID
        elif box.kind == "solid":
            if box.density is None and mat is None:
                raise ValueError(f"{scene.path}: box[{ib}].density is required for a solid "
                                 "box when no material is given")
            rho = np.full(x.shape[0], box.density if box.density is not None else mat.rho_s)
            kind, phase = P.KIND_MATTER, P.PHASE_SOLID
        else:
            rho_w = box.density if box.density is not None else (
                rho0 if scene.physics.fluid or mat is None else mat.rho_s)
            rho = np.full(x.shape[0], rho_w)
            kind, phase = P.KIND_WALL, P.PHASE_SOLID
        fields = dict(m=rho * vol, rho=rho, kind=kind, phase=phase, T=box.temperature,
                      heat_bc=heat_code[box.heat], volume0=vol, material=0)
        if params_table is not None:
            fields["h"] = enthalpy_from_temperature(box.temperature, params_table[0])
        if box.velocity is not None:
            fields["v"] = np.array(box.velocity)
        chunks.append((x, fields))
    total = sum(c[0].shape[0] for c in chunks)
    parts = P.Particles(dim, total)
    for x, fields in chunks:
        parts.add(x, **fields)
    return parts
