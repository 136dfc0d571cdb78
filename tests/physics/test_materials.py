"""sph_server.base.materials: shipped data, strict loading of user TOML files."""

import math
from pathlib import Path

import pytest

from sph_server.base.materials import DATA_DIR, MaterialError, load_material

REQUIRED = ("rho_s", "rho_l", "c_s", "c_l", "k_s", "k_l", "T_solidus", "T_liquidus", "T_vap",
            "H_f", "H_v", "m_v", "sigma_m", "dsigma_dT", "mu_l", "E", "nu", "alpha_lin")
AMU = 1.66053906660e-27


@pytest.mark.parametrize("name", ["iron", "aluminium"])
def test_shipped_materials_have_every_attribute_with_a_source(name):
    mat = load_material(name)
    assert mat.name == name and mat.optics_table == name
    for key in REQUIRED:
        value = getattr(mat, key)
        assert isinstance(value, float) and math.isfinite(value), key
        assert mat.sources[key].strip(), key
    # the optics table the ray tracer will look up exists
    csv = Path(__file__).resolve().parents[2] / "raytracer_client" / "data" / f"{name}.csv"
    assert csv.exists()


@pytest.mark.parametrize("name, molar_mass", [("iron", 55.845), ("aluminium", 26.9815)])
def test_vapour_molecule_mass_is_molar_mass_over_avogadro(name, molar_mass):
    assert load_material(name).m_v == pytest.approx(molar_mass * AMU, rel=1e-4)


@pytest.mark.parametrize("name, sensible", [("iron", 1.25e6), ("aluminium", 0.66e6)])
def test_effective_c_s_reproduces_sensible_enthalpy_300K_to_melting(name, sensible):
    mat = load_material(name)
    assert mat.c_s * (mat.T_solidus - 300.0) == pytest.approx(sensible, rel=0.02)


def test_iron_values_from_reference_correlations():
    fe = load_material("iron")
    assert fe.T_solidus == fe.T_liquidus == 1811.0          # pure metal: plateau
    assert fe.k_liquid(1900.0) == pytest.approx(36.349 + 9.6207e-3 * 89.0, rel=1e-12)  # Assael 2017
    assert fe.rho_liquid(2000.0) == pytest.approx(7034.96 - 0.926 * 189.0, rel=1e-12)  # Assael 2006
    assert fe.mu_l == pytest.approx(1e-3 * 10 ** (-0.7209 + 2694.85 / 1811.0), rel=2e-3)
    assert fe.k_s == pytest.approx(80.2)
    assert fe.k_solid(700.0) == pytest.approx(0.5 * (54.7 + 43.3))
    assert fe.k_solid(1700.0) == pytest.approx(32.1)        # held constant beyond the table
    # Clausius-Clapeyron exponent of physics_data.md §1: m_v H_v / k_B = 40 904 K
    assert fe.m_v * fe.H_v / 1.380649e-23 == pytest.approx(40904.0, rel=1e-3)


def test_aluminium_viscosity_at_melting():
    al = load_material("aluminium")
    assert al.mu_l == pytest.approx(1e-3 * 10 ** (-0.7324 + 803.49 / 933.47), rel=2e-3)


def _user_file(tmp_path, edit):
    text = (DATA_DIR / "iron.toml").read_text()
    text = edit(text)
    path = tmp_path / "user.toml"
    path.write_text(text)
    return path


def test_user_file_loads_by_path(tmp_path):
    path = _user_file(tmp_path, lambda t: t.replace('value = 1811.0\nsource = "CRC Handbook, melting point of pure Fe (pure',
                                                    'value = 1840.0\nsource = "mushy (pure'))
    mat = load_material(path)
    assert mat.T_liquidus == 1840.0 and mat.T_solidus == 1811.0
    assert mat.path == str(path)


@pytest.mark.parametrize("edit, words", [
    (lambda t: t + '\n[colour]\nvalue = 1.0\nsource = "x"\n', ["colour"]),
    (lambda t: t.replace("[c_l]\nvalue = 824.0", "[c_l]\nvalu = 824.0"), ["c_l"]),
    (lambda t: t.replace("[H_f]\nvalue = 2.47e5", "[H_f]\nvalue = -2.47e5"), ["H_f", "positive"]),
    (lambda t: t.replace('value = 1811.0\nsource = "CRC Handbook, melting point of pure Fe (pure',
                         'value = 1700.0\nsource = "x (pure'), ["T_liquidus"]),
    (lambda t: t.replace("[T_vap]\nvalue = 3134.0", "[T_vap]\nvalue = 1500.0"), ["T_vap"]),
    (lambda t: t.replace("[nu]\nvalue = 0.29", "[nu]\nvalue = 0.7"), ["nu"]),
    (lambda t: t.replace("[k_l]\nvalue = 36.349\nslope = 9.6207e-3", "[k_l]\nvalue = 36.349\nslope = -9.6207e-2"),
     ["k_l", "T_vap"]),
    (lambda t: t.replace("[mu_l]\nvalue = 5.85e-3\n", "[mu_l]\nvalue = nan\n"), ["mu_l", "finite"]),
    (lambda t: t.replace("T = [300.0, 400.0,", "T = [400.0, 300.0,"), ["k_s.T", "increasing"]),
    (lambda t: t.replace('[E]\nvalue = 211.0e9\nsource = "room-temperature Young\'s modulus of Fe [H]; drops strongly above ~0.6 T_m"\n', ""),
     ["missing", "E"]),
])
def test_bad_user_file_is_an_error_naming_key_and_file(tmp_path, edit, words):
    path = _user_file(tmp_path, edit)
    assert path.read_text() != (DATA_DIR / "iron.toml").read_text(), "edit did not apply"
    with pytest.raises(MaterialError) as exc:
        load_material(path)
    msg = str(exc.value)
    assert str(path) in msg
    for w in words:
        assert w in msg


def test_unknown_shipped_name_lists_the_known_ones():
    with pytest.raises(MaterialError, match="iron"):
        load_material("unobtainium")


def test_material_is_frozen_hashable_and_picklable():
    import dataclasses
    import pickle
    fe = load_material("iron")
    assert pickle.loads(pickle.dumps(fe)) == fe
    assert hash(fe) == hash(load_material("iron"))
    with pytest.raises(dataclasses.FrozenInstanceError):
        fe.c_s = 1.0
    with pytest.raises(TypeError):
        fe.sources["c_s"] = "x"


def test_missing_or_broken_files_name_the_file(tmp_path):
    """A material or scene file that is missing or not TOML is an error naming that file
    (one reader, sph_server.base.toml_files.read_toml, for both)."""
    from sph_server.base.scene import SceneError, load_scene

    missing = tmp_path / "nope.toml"
    broken = tmp_path / "broken.toml"
    broken.write_text("name = \n")
    with pytest.raises(MaterialError, match=f"material file not found: {missing}"):
        load_material(missing)
    with pytest.raises(SceneError, match=f"scene file not found: {missing}"):
        load_scene(missing)
    with pytest.raises(MaterialError, match=f"{broken}: not valid TOML"):
        load_material(broken)
    with pytest.raises(SceneError, match=f"{broken}: not valid TOML"):
        load_scene(broken)
