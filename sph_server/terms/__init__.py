"""Physics terms: one protocol, one registry, one place that turns a scene into terms.

A *term* is one piece of physics the scene switches on by name: the WCSPH melt with its
Adami walls, heat conduction, the elastic solid, laser heating, phase change, spatter
ejection, recoil, surface tension (with or without Marangoni) and the heating time-step
limit. Each is registered by ``(kind, method)`` (:func:`term`); every kind has an explicit
"none" (or, for the solid, "rigid": rigid solid particles are walls to the melt and need no
term of their own). :func:`build_terms` is the only place where a scene becomes terms; a
term that is off is never built, never called and allocates nothing.

The protocol (:class:`Term`; :class:`TermBase` gives the no-op defaults):

* ``add_rates(sim, r)`` — add this term's rates into ``r.a (n, dim) m/s^2``,
  ``r.drho (n,) kg/(m^3 s)``, ``r.dh (n,) W/kg`` (None without a thermal state) and
  ``r.dS (n, dim, dim) Pa/s``; called at every rate evaluation in the order of ``KINDS``
  (the order is part of the arithmetic: results are bit for bit only in this order). The
  rates are zero when the first term is called.
* ``replay_rates(sim, r)`` — with ``[solver] reuse_rates``, after the heat sources alone
  changed: add this term's rates again on top of the rates kept before the heat-source term
  (``Simulation._replace_heat_sources``; called for the heat-source term and every term
  after it). Default: ``add_rates``; a term that reads neither the heat sources nor dh may
  add what its last ``add_rates`` added.
* ``dt_limits(sim) -> {name: s}`` — the term's time-step limits.
* ``after_step(sim)`` — after every accepted step, in the order of ``KINDS`` (phase
  change, deletion, redeposit, bookkeeping); ``book_step(sim, dt)`` before it, while the
  particles are those the step integrated (energy booking).
* ``on_permute(order)`` — particles were reordered or deleted (new row r = old row
  ``order[r]``): per-particle state of the term follows.
* ``before_rebuild(sim)`` — a neighbour build is about to start (the old list and order are
  still there; the rows are then reordered, ``on_permute``, and the list rebuilt).

``sph_server.terms.catalogue`` imports the modules that register the terms; ``docs/
internals.md`` says how to add one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, ClassVar, Protocol

import numpy as np


@dataclass(frozen=True)
class Field:
    """One per-particle array a term owns or reads: name, shape ('(n,)', '(n, dim)') and unit."""

    name: str
    shape: str
    unit: str


@dataclass
class Rates:
    """The rates one evaluation fills (the arrays are the Simulation's buffers).

    a : (n, dim) float64, m/s^2;  drho : (n,) float64, kg/(m^3 s);
    dh : (n,) float64, W/kg or None (no thermal state);
    dS : (n, dim, dim) float64, Pa/s (empty without an elastic solid);
    fast : bool — with solid substeps: also evaluate the solid's own (fast) rates.
    """

    a: np.ndarray
    drho: np.ndarray
    dh: np.ndarray | None
    dS: np.ndarray
    fast: bool = True


class Term(Protocol):
    """What every physics term offers (module docstring)."""

    kind: ClassVar[str]
    method: ClassVar[str]
    name: str
    fields: ClassVar[tuple[Field, ...]]
    #: the term reads T: the temperatures are refreshed from h before every evaluation
    reads_temperature: ClassVar[bool]

    def add_rates(self, sim, r: Rates) -> None: ...
    def replay_rates(self, sim, r: Rates) -> None: ...
    def dt_limits(self, sim) -> dict: ...
    def book_step(self, sim, dt: float) -> None: ...
    def after_step(self, sim) -> None: ...
    def on_permute(self, order: np.ndarray) -> None: ...
    def before_rebuild(self, sim) -> None: ...


class TermBase:
    """No-op defaults of the :class:`Term` protocol (a term overrides what it does)."""

    kind: ClassVar[str] = ""
    method: ClassVar[str] = ""
    fields: ClassVar[tuple[Field, ...]] = ()
    reads_temperature: ClassVar[bool] = False

    def add_rates(self, sim, r: Rates) -> None:
        return None

    def replay_rates(self, sim, r: Rates) -> None:
        self.add_rates(sim, r)

    def dt_limits(self, sim) -> dict:
        return {}

    def book_step(self, sim, dt: float) -> None:
        return None

    def after_step(self, sim) -> None:
        return None

    def on_permute(self, order) -> None:
        return None

    def before_rebuild(self, sim) -> None:
        return None


#: (kind, method) -> factory(scene, sim) -> Term or None
_REGISTRY: dict[tuple[str, str], Callable] = {}


def term(kind: str, method: str):
    """Register ``factory(scene, sim) -> Term | None`` (a class or a function) as ``method``
    of ``kind``; a class gets ``kind`` and ``method`` set."""
    if kind not in _CHOOSERS:
        raise ValueError(f"unknown term kind {kind!r}; kinds: {list(_CHOOSERS)}")

    def register(factory):
        key = (kind, method)
        if key in _REGISTRY:
            raise ValueError(f"term {kind}/{method} is registered twice")
        _REGISTRY[key] = factory
        if isinstance(factory, type):
            factory.kind, factory.method = kind, method
        return factory

    return register


def methods(kind: str) -> list[str]:
    """The registered methods of ``kind``."""
    _load_catalogue()
    return sorted(m for k, m in _REGISTRY if k == kind)


def coupled_scene(scene) -> bool:
    """The scene runs in exchange windows (``coupling.exchange_interval_s``): it has a laser,
    phase change or surface tension."""
    ph = scene.physics
    return (scene.sections.get("laser") is not None or ph.phase_change or ph.surface_tension)


def _phase_change(scene, sim):
    ph = scene.physics
    if not ph.phase_change:
        return "none"
    return "enthalpy_mass_flux" if ph.evaporation == "mass_flux" else "enthalpy"


def _surface_tension(scene, sim):
    ph = scene.physics
    if not ph.surface_tension:
        return "none"
    return "csf_marangoni" if ph.marangoni else "csf"


def _laser_heating(scene, sim):
    if scene.sections.get("laser") is not None:
        return "ray_traced"
    return "held" if sim.has_thermal else "none"


#: every kind, in the order of the rate evaluation and the after-step hooks, with the rule
#: that reads its method from the scene
_CHOOSERS: dict[str, Callable] = {
    "conduction": lambda sc, sim: sc.solver.conduction if sc.physics.heat_conduction else "none",
    "fluid": lambda sc, sim: "wcsph_adami" if sc.physics.fluid else "none",
    "solid": lambda sc, sim: sc.physics.solid,
    "phase_change": _phase_change,
    # spatter that left the plate's box is deleted (in exchange-window runs with a melt)
    "ejection": lambda sc, sim: "bounding_box" if sc.physics.fluid and coupled_scene(sc) else "none",
    "laser_heating": _laser_heating,
    "recoil": lambda sc, sim: ("chen_wang_" + sc.physics.recoil_mode) if sc.physics.recoil else "none",
    "surface_tension": _surface_tension,
    "heating_limit": lambda sc, sim: ("latent_fraction"
                                      if sc.sections.get("laser") is not None or sc.physics.phase_change
                                      else "none"),
}
KINDS = tuple(_CHOOSERS)


def method_for(kind: str, scene, sim) -> str:
    """The method of ``kind`` the scene asks for."""
    return _CHOOSERS[kind](scene, sim)


def build_terms(scene, sim) -> list:
    """The terms of ``scene`` for ``sim``, in the order of ``KINDS`` (None entries dropped).

    Raises ValueError naming the kind and the method when the scene asks for a method that
    is not registered."""
    _load_catalogue()
    out = []
    for kind in KINDS:
        method = method_for(kind, scene, sim)
        factory = _REGISTRY.get((kind, method))
        if factory is None:
            raise ValueError(f"{scene.path}: no {kind} term {method!r}; registered: "
                             f"{methods(kind)}")
        t = factory(scene, sim)
        if t is not None:
            out.append(t)
    return out


def _load_catalogue():
    import sph_server.terms.catalogue  # noqa: F401  (registers the terms)


class LegacyTerm(TermBase):
    """A term object written to the older duck-typed interface (``name``,
    ``add_rates(sim, a, dh)``, optional ``dt_limit(sim) -> s``, ``after_step(sim)``,
    ``on_permute(order)``), given the :class:`Term` protocol once, at registration."""

    kind = "registered"
    method = "legacy"
    reads_temperature = True

    def __init__(self, obj):
        if not hasattr(obj, "name") or not callable(getattr(obj, "add_rates", None)):
            raise TypeError("a term needs a 'name' and an 'add_rates(sim, a, dh)' method")
        self.obj = obj
        self.name = obj.name
        nothing = lambda *args: None  # noqa: E731
        self._dt_limit = getattr(obj, "dt_limit", None)
        self._after_step = getattr(obj, "after_step", nothing)
        self._on_permute = getattr(obj, "on_permute", nothing)

    def add_rates(self, sim, r):
        self.obj.add_rates(sim, r.a, r.dh)

    def dt_limits(self, sim):
        return {} if self._dt_limit is None else {self.name: float(self._dt_limit(sim))}

    def after_step(self, sim):
        self._after_step(sim)

    def on_permute(self, order):
        self._on_permute(order)
