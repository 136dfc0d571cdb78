"""The term registry: one method per kind from the scene, a 'none' per kind, no silent drop."""

import pytest

from sph_server import terms as T
from sph_server.base.scene import load_scene, scene_from_dict
from sph_server.solver.simulation import Simulation
from tests.terms.harness import lattice

DATA = __import__("pathlib").Path(__file__).resolve().parents[1] / "data"


def test_every_kind_has_a_none():
    for kind in T.KINDS:
        ms = T.methods(kind)
        assert ("none" in ms) or (kind == "solid" and "rigid" in ms), (kind, ms)


def test_the_tiny_weld_gets_what_its_scene_says():
    """phase change, recoil and the laser's heating from the scene itself (from_scene used to
    drop phase change, recoil and surface tension)."""
    sim = Simulation.from_scene(load_scene(DATA / "tiny_spot_weld.toml"))
    got = {t.kind: t.method for t in sim.terms}
    assert got == {"conduction": "corrected", "fluid": "wcsph_adami",
                   "phase_change": "enthalpy_mass_flux", "ejection": "bounding_box",
                   "laser_heating": "ray_traced", "recoil": "chen_wang_increment",
                   "heating_limit": "latent_fraction"}
    assert [t.kind for t in sim.terms] == [k for k in T.KINDS if k in got]  # rate order


def test_surface_tension_with_and_without_marangoni():
    doc = {"dim": 3, "material": "iron",
           "physics": {"fluid": True, "gravity": False, "surface_tension": True},
           "fluid": {"c0": 20.0}, "solver": {"dx": 4e-5},
           "box": [{"kind": "fluid", "lower": [0, 0, 0], "upper": [2e-4] * 3,
                    "temperature": 2000.0}]}
    st = lattice(doc).term("surface_tension")
    assert st.method == "csf" and not st.marangoni
    doc["physics"]["marangoni"] = True
    st = lattice(doc).term("surface_tension")
    assert st.method == "csf_marangoni" and st.marangoni


def test_a_term_that_is_off_is_not_built():
    sim = lattice({"dim": 2, "physics": {"fluid": True, "gravity": True},
                   "fluid": {"rho0": 1000.0, "c0": 10.0}, "solver": {"dx": 1e-3},
                   "box": [{"kind": "fluid", "lower": [0, 0], "upper": [0.01, 0.01]}]})
    assert [t.kind for t in sim.terms] == ["fluid"]
    assert sim.term("recoil") is None and sim.term("conduction") is None


def test_an_unregistered_method_is_an_error_naming_the_kind(monkeypatch):
    scene = scene_from_dict({"version": 1, "name": "x", "dim": 2, "end_time": 1.0,
                             "physics": {"fluid": True}, "fluid": {"rho0": 1.0, "c0": 1.0},
                             "solver": {"dx": 1e-3},
                             "box": [{"kind": "fluid", "lower": [0, 0], "upper": [0.01, 0.01]}]},
                            "x")
    monkeypatch.setitem(T._CHOOSERS, "fluid", lambda sc, sim: "sph_of_the_future")
    with pytest.raises(ValueError, match="no fluid term 'sph_of_the_future'"):
        Simulation.from_scene(scene)


def test_a_registered_term_must_follow_the_protocol():
    sim = lattice({"dim": 2, "physics": {"fluid": True},
                   "fluid": {"rho0": 1000.0, "c0": 10.0}, "solver": {"dx": 1e-3},
                   "box": [{"kind": "fluid", "lower": [0, 0], "upper": [0.01, 0.01]}]})
    with pytest.raises(TypeError, match="add_rates"):
        sim.register_term(object())
