"""Strict TOML scenes loaded into frozen dataclasses.

A scene is SI throughout.  Layout (every key documented on its dataclass, in
:mod:`sph_server.base.scene_sections` and :mod:`sph_server.base.scene_boxes`)::

    version = 1
    name = "dam_break_2d"
    dim = 2
    end_time = 0.5                  # s
    material = "iron"               # shipped name or path (relative to the scene file);
                                    # needed when heat conduction is on
    [physics]   switches            (PhysicsConfig)
    [fluid]     WCSPH parameters    (FluidConfig)
    [solver]    dx, kernel, limits  (SolverConfig)
    [output]    intervals           (OutputConfig)
    [domain]    symmetry planes     (DomainConfig), optional
    [[box]]     particle boxes      (BoxConfig), one table per box

Strictness: an unknown key, a value of the wrong type, or an impossible value raises
:class:`SceneError` naming the key and the file.  A new section is one dataclass with a
``validate`` method plus one entry in ``SECTIONS`` (``register_section``): the laser and
coupling engineers add ``[laser]`` and ``[coupling]`` that way; a registered section that
a scene leaves out is ``None`` in ``Scene.sections``.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

from sph_server.base.scene_boxes import BYTES_PER_PARTICLE, BoxConfig, box_particle_count
from sph_server.base.scene_sections import (
    CouplingConfig, DomainConfig, FluidConfig, LaserConfig, OutputConfig, PhysicsConfig,
    SolverConfig)
from sph_server.base.toml_files import read_toml


SCENE_VERSION = 1


class SceneError(ValueError):
    """A scene file is malformed or holds an impossible value (message names key and file)."""


#: section name -> dataclass; add a section with register_section
SECTIONS: dict[str, type] = {
    "physics": PhysicsConfig,
    "fluid": FluidConfig,
    "solver": SolverConfig,
    "output": OutputConfig,
    "laser": LaserConfig,
    "coupling": CouplingConfig,
    "domain": DomainConfig,
}

_TOP_KEYS = {"version": int, "name": str, "dim": int, "end_time": float, "material": str}


def register_section(name: str, cls: type) -> None:
    """Make ``[name]`` a known scene table, parsed strictly into dataclass ``cls``."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"section {name!r} must be a dataclass")
    if name in _TOP_KEYS or name == "box":
        raise ValueError(f"section name {name!r} is taken")
    SECTIONS[name] = cls


@dataclass(frozen=True)
class Scene:
    """A loaded scene. ``sections`` maps every registered section name to its config
    (``None`` for optional sections the file leaves out, e.g. ``laser``)."""

    name: str
    dim: int
    end_time: float
    material: str | None
    physics: PhysicsConfig
    fluid: FluidConfig
    solver: SolverConfig
    output: OutputConfig
    boxes: tuple[BoxConfig, ...]
    sections: dict = field(default_factory=dict, compare=False)
    path: str = ""
    version: int = SCENE_VERSION

    def to_dict(self) -> dict:
        """Resolved scene (every default filled in) as plain JSON-able data."""
        def conv(obj):
            if dataclasses.is_dataclass(obj):
                return {f.name: conv(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
            if isinstance(obj, (list, tuple)):
                return [conv(o) for o in obj]
            if isinstance(obj, dict):
                return {k: conv(v) for k, v in obj.items()}
            if isinstance(obj, float) and not math.isfinite(obj):
                return str(obj)
            return obj

        d = {"version": self.version, "name": self.name, "dim": self.dim,
             "end_time": self.end_time, "material": self.material, "path": self.path,
             "physics": conv(self.physics), "fluid": conv(self.fluid),
             "solver": conv(self.solver), "output": conv(self.output),
             "box": [conv(b) for b in self.boxes]}
        for k, v in self.sections.items():
            if k not in d:
                d[k] = conv(v)
        return d

    def material_path(self):
        """The material reference resolved against the scene file's folder (or the name)."""
        if self.material is None:
            return None
        p = Path(self.material)
        if self.path and (p.suffix.lower() == ".toml" or len(p.parts) > 1) and not p.is_absolute():
            return str(Path(self.path).parent / p)
        return self.material


# ----------------------------------------------------------------------------- parsing
def _convert(value, tp, err, key):
    """Convert a TOML value to annotation ``tp`` (float, int, bool, str, tuple, optional)."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        if len(inner) > 1:  # e.g. int | str: the value must be one of them as it is
            for a in inner:
                if a is int and isinstance(value, int) and not isinstance(value, bool):
                    return value
                if a is str and isinstance(value, str):
                    return value
            names = " or ".join("an integer" if a is int else "a string" for a in inner)
            err(key, f"must be {names}, got {value!r}")
        return _convert(value, inner[0], err, key)
    if tp is bool:
        if not isinstance(value, bool):
            err(key, f"must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            err(key, f"must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            err(key, f"must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):  # TOML has inf and nan; no scene number may be either
            err(key, f"must be a finite number, got {value}")
        return value
    if tp is str:
        if not isinstance(value, str):
            err(key, f"must be a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list):
            err(key, f"must be a list, got {value!r}")
        return tuple(_convert(v, args[0], err, key) for v in value)
    raise TypeError(f"unsupported annotation {tp} for {key}")


def _build(cls, table, where, path):
    """Strictly build dataclass ``cls`` from TOML table ``table``."""

    def err(key, msg):
        raise SceneError(f"{path}: '{where}{key}' {msg}")

    if not isinstance(table, dict):
        raise SceneError(f"{path}: '{where.rstrip('.')}' must be a table")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in table:
        if key not in names:
            raise SceneError(
                f"{path}: unknown key '{where}{key}' (known: {sorted(names)})")
    kwargs = {k: _convert(v, hints[k], err, k) for k, v in table.items()}
    obj = cls(**kwargs)
    if hasattr(obj, "validate"):
        obj.validate(err)
    return obj


def load_scene(path) -> Scene:
    """Load and validate a scene file.

    Raises
    ------
    SceneError
        (a ValueError) naming the offending key and the file.
    """
    path = Path(path)
    return scene_from_dict(read_toml(path, SceneError, "scene"), str(path))


def scene_from_dict(doc: dict, path: str = "<dict>") -> Scene:
    """Build a :class:`Scene` from parsed TOML data (``path`` is used in messages)."""

    def err(key, msg):
        raise SceneError(f"{path}: '{key}' {msg}")

    known = set(_TOP_KEYS) | set(SECTIONS) | {"box"}
    for key in doc:
        if key not in known:
            raise SceneError(f"{path}: unknown key '{key}' (known: {sorted(known)})")
    top = {}
    for key, tp in _TOP_KEYS.items():
        if key in doc:
            top[key] = _convert(doc[key], tp, err, key)
    version = top.get("version", SCENE_VERSION)
    if version != SCENE_VERSION:
        err("version", f"must be {SCENE_VERSION}, got {version}")
    for key in ("name", "dim", "end_time"):
        if key not in top:
            err(key, "is required")
    dim = top["dim"]
    if dim not in (2, 3):
        err("dim", f"must be 2 or 3, got {dim}")
    if not top["end_time"] > 0 or not math.isfinite(top["end_time"]):
        err("end_time", f"must be > 0 and finite, got {top['end_time']}")

    sections = {}
    for name, cls in SECTIONS.items():
        if name in doc:
            sections[name] = _build(cls, doc[name], f"{name}.", path)
        elif name in ("physics", "fluid", "output"):
            sections[name] = cls()
        elif name == "solver":
            err("solver", "table is required (at least solver.dx)")
        else:
            sections[name] = None

    boxes_raw = doc.get("box", [])
    if not isinstance(boxes_raw, list) or not boxes_raw:
        err("box", "at least one [[box]] table is required")
    boxes = []
    for ib, b in enumerate(boxes_raw):
        box = _build(BoxConfig, b, f"box[{ib}].", path)
        for key in ("lower", "upper", "cut_lower", "cut_upper", "velocity"):
            val = getattr(box, key)
            if val is not None and len(val) != dim:
                err(f"box[{ib}].{key}", f"must have {dim} entries (dim = {dim}), got {len(val)}")
        boxes.append(box)

    physics, fluid = sections["physics"], sections["fluid"]
    if physics.fluid:
        if fluid.c0 is None:
            err("fluid.c0", "is required when physics.fluid is on")
        if fluid.rho0 is None and "material" not in top:
            err("fluid.rho0", "is required when physics.fluid is on and no material is given")
        if physics.laminar_viscosity and fluid.nu is None and "material" not in top:
            err("fluid.nu", "is required for laminar viscosity when no material is given")
        if not any(b.kind == "fluid" for b in boxes) and not physics.phase_change:
            err("box", "physics.fluid is on but no box has kind = 'fluid'")
    if physics.heat_conduction and "material" not in top:
        err("material", "is required when physics.heat_conduction is on")
    if ((physics.phase_change or physics.surface_tension or sections.get("laser") is not None)
            and "material" not in top):
        err("material", "is required for phase change, surface tension and a laser")
    if sections.get("laser") is not None:
        if dim != 3:
            err("dim", "a scene with [laser] must be 3D (the ray tracer traces 3D surfaces)")
        if not physics.heat_conduction:
            err("physics.heat_conduction", "must be true in a scene with [laser]")
    elif sections.get("coupling") is not None:
        err("coupling", "a [coupling] table needs a [laser] table")
    if sections["solver"].solid_conduction_tolerance > 0.0 and physics.solid != "elastic":
        err("solver.solid_conduction_tolerance", "acts only on an elastic solid: it needs "
            "physics.solid = 'elastic' (or 0)")
    domain = sections.get("domain")
    if domain is not None and domain.symmetry:
        _check_symmetry(domain, dim, boxes, physics, sections.get("laser"), err)
    if physics.fluid and fluid.c0 is not None:
        # float products overflow to inf (``**`` would raise OverflowError)
        if not math.isfinite((fluid.rho0 or 1.0) * fluid.c0 * fluid.c0 / fluid.gamma):
            err("fluid.c0", f"gives a Tait stiffness rho0 c0^2 / gamma that overflows "
                            f"(rho0 = {fluid.rho0}, c0 = {fluid.c0})")

    solver = sections["solver"]
    n_est = sum(box_particle_count(b, solver.dx) for b in boxes)
    gb = n_est * BYTES_PER_PARTICLE[dim] / 1e9
    if not gb <= solver.memory_limit_GB:
        err("solver.memory_limit_GB",
            f"= {solver.memory_limit_GB:g} GB is less than this scene needs: its boxes hold about "
            f"{n_est:.3g} particles at solver.dx = {solver.dx:g} m, about {gb:.3g} GB at "
            f"{BYTES_PER_PARTICLE[dim]} bytes per particle; make dx larger or the boxes smaller, "
            "or raise solver.memory_limit_GB if the machine has the memory")
    if solver.reuse_rates and physics.solid == "elastic":
        err("solver.reuse_rates", "is not supported with physics.solid = 'elastic' (the "
                                  "solid's stress rates and substep rates are not carried)")
    if physics.recoil and physics.recoil_area == "spot" and sections.get("laser") is None:
        err("physics.recoil_area", "'spot' needs a [laser] table (A = π (spot_diameter_m/2)²)")

    return Scene(
        name=top["name"], dim=dim, end_time=top["end_time"], material=top.get("material"),
        physics=physics, fluid=fluid, solver=sections["solver"], output=sections["output"],
        boxes=tuple(boxes), sections=sections, path=path, version=version,
    )


def _check_symmetry(domain, dim, boxes, physics, laser, err):
    """Boxes on the positive side of every plane, the beam axis in the planes, no elastic solid."""
    from sph_server.base.symmetry import PLANE_AXES

    for name in domain.symmetry:
        a = PLANE_AXES[name]
        if a >= dim - 1:
            err("domain.symmetry", f"plane {name!r} is not vertical in a {dim}D scene "
                                   f"(the last axis is vertical)")
        for ib, b in enumerate(boxes):
            if b.lower[a] < 0.0:
                label = f" ({b.name})" if b.name else ""
                err(f"box[{ib}].lower", f"box[{ib}]{label} crosses the symmetry plane {name} = 0 "
                                        f"(lower[{a}] = {b.lower[a]}); with domain.symmetry the "
                                        f"boxes must start at the plane or beyond it")
        if laser is not None:
            if laser.position is not None and laser.position[a] != 0.0:
                err("laser.position", f"must lie in the symmetry plane {name} = 0 "
                                      f"(position[{a}] = {laser.position[a]})")
            if laser.velocity is not None and laser.velocity[a] != 0.0:
                err("laser.velocity", f"must move along the symmetry plane {name} = 0 "
                                      f"(velocity[{a}] = {laser.velocity[a]})")
    if physics.solid == "elastic":
        err("domain.symmetry", "is not supported with physics.solid = 'elastic' "
                               "(the ghosts do not carry the solid's stress)")
