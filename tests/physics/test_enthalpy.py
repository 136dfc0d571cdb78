"""sph_server.heat.enthalpy: h <-> T through every range of paper Fig. 1."""

import dataclasses

import numpy as np
import pytest

from sph_server.heat import enthalpy as en
from sph_server.base.materials import load_material


def _materials():
    fe = load_material("iron")
    mushy = dataclasses.replace(fe, name="iron-mushy", T_solidus=1790.0, T_liquidus=1840.0)
    return [fe, load_material("aluminium"), mushy]


@pytest.fixture(params=_materials(), ids=lambda m: m.name)
def mat(request):
    return request.param


def test_range_boundaries_are_paper_eq4(mat):
    p = en.thermo_params(mat)
    assert p.shape == (en.N_THERMO,) and p.dtype == np.float64
    h_sol = mat.c_s * mat.T_solidus
    assert en.h_solidus(p) == pytest.approx(h_sol, rel=1e-15)
    assert en.h_liquidus(p) == pytest.approx(h_sol + mat.H_f, rel=1e-15)
    h_ev0 = mat.c_s * mat.T_solidus + mat.H_f + mat.c_l * (mat.T_vap - mat.T_liquidus)
    assert en.h_evap_start(p) == pytest.approx(h_ev0, rel=1e-15)
    assert en.h_evap_end(p) == pytest.approx(h_ev0 + mat.H_v, rel=1e-15)


def test_temperature_in_each_range(mat):
    p = en.thermo_params(mat)
    T = en.temperature_from_enthalpy
    assert T(mat.c_s * 0.6 * mat.T_solidus, p) == pytest.approx(0.6 * mat.T_solidus)
    h_mid_melt = en.h_solidus(p) + 0.5 * mat.H_f
    assert T(h_mid_melt, p) == pytest.approx(0.5 * (mat.T_solidus + mat.T_liquidus))
    assert T(en.h_liquidus(p) + mat.c_l * 100.0, p) == pytest.approx(mat.T_liquidus + 100.0)
    assert T(en.h_evap_start(p) + 0.3 * mat.H_v, p) == mat.T_vap
    assert T(en.h_evap_end(p) + 1e6, p) == mat.T_vap


def test_round_trip_T_h_T_through_every_range(mat):
    p = en.thermo_params(mat)
    Ts = np.concatenate([np.linspace(1.0, mat.T_solidus * (1 - 1e-9), 200),
                         np.linspace(mat.T_solidus, mat.T_liquidus, 7)[1:-1],
                         np.linspace(mat.T_liquidus * (1 + 1e-9), mat.T_vap * (1 - 1e-9), 200)])
    for T in Ts:
        h = en.enthalpy_from_temperature(T, p)
        assert en.temperature_from_enthalpy(h, p) == pytest.approx(T, rel=1e-12, abs=1e-9)


def test_round_trip_h_T_h_off_plateaus(mat):
    p = en.thermo_params(mat)
    hs = np.linspace(1e3, en.h_evap_start(p) * (1 - 1e-9), 3001)
    plateau = (hs >= en.h_solidus(p)) & (hs <= en.h_liquidus(p)) & (mat.T_solidus == mat.T_liquidus)
    for h in hs[~plateau]:
        back = en.enthalpy_from_temperature(en.temperature_from_enthalpy(h, p), p)
        assert back == pytest.approx(h, rel=1e-10)


def test_plateaus_return_their_start_and_hold_temperature():
    fe = load_material("iron")
    p = en.thermo_params(fe)
    for f in (0.0, 0.25, 0.5, 1.0):
        assert en.temperature_from_enthalpy(en.h_solidus(p) + f * fe.H_f, p) == 1811.0
        assert en.temperature_from_enthalpy(en.h_evap_start(p) + f * fe.H_v, p) == fe.T_vap
    assert en.enthalpy_from_temperature(1811.0, p) == en.h_solidus(p)
    assert en.enthalpy_from_temperature(fe.T_vap, p) == en.h_evap_start(p)
    assert en.enthalpy_from_temperature(fe.T_vap + 500.0, p) == en.h_evap_start(p)


def test_temperature_is_continuous_and_non_decreasing(mat):
    p = en.thermo_params(mat)
    h = np.linspace(0.0, en.h_evap_end(p) * 1.1, 200001)
    T = np.empty_like(h)
    en.temperatures_from_enthalpy(h, p, T)
    assert np.all(np.diff(T) >= 0.0)
    # continuity: the largest jump is the slope times the grid step, never a latent jump
    dh = h[1] - h[0]
    assert np.max(np.diff(T)) <= dh / min(mat.c_s, mat.c_l) * (1 + 1e-9) + 1e-9
    # array and scalar forms agree
    idx = np.arange(0, h.size, 997)
    assert np.array_equal(T[idx], [en.temperature_from_enthalpy(x, p) for x in h[idx]])


def test_enthalpy_ranges(mat):
    p = en.thermo_params(mat)
    r = en.enthalpy_range
    assert r(en.h_solidus(p) * 0.99, p) == en.SOLID
    assert r(en.h_solidus(p), p) == en.MELTING and r(en.h_liquidus(p), p) == en.MELTING
    assert r(en.h_liquidus(p) + 1.0, p) == en.LIQUID
    assert r(en.h_evap_start(p), p) == en.EVAPORATING and r(en.h_evap_end(p), p) == en.EVAPORATING
    assert r(en.h_evap_end(p) + 1.0, p) == en.EVAPORATED


def test_conductivity_and_heat_capacity():
    fe = load_material("iron")
    p = en.thermo_params(fe)
    assert en.conductivity(300.0, p) == pytest.approx(80.2)
    assert en.conductivity(900.0, p) == pytest.approx(0.5 * (43.3 + 32.8))
    assert en.conductivity(1900.0, p) == pytest.approx(fe.k_liquid(1900.0))
    assert en.conductivity(5000.0, p) == pytest.approx(fe.k_liquid(fe.T_vap))
    # plateau: blend by liquid fraction
    h_half = en.h_solidus(p) + 0.5 * fe.H_f
    assert en.conductivity_from_enthalpy(h_half, p) == pytest.approx(0.5 * (32.1 + 36.349))
    assert en.heat_capacity(1000.0, p) == fe.c_s and en.heat_capacity(2500.0, p) == fe.c_l
    mushy = dataclasses.replace(fe, T_solidus=1790.0, T_liquidus=1840.0)
    pm = en.thermo_params(mushy)
    k_mid = en.conductivity(1815.0, pm)
    assert k_mid == pytest.approx(0.5 * (32.1 + 36.349))
    assert en.heat_capacity(1815.0, pm) == pytest.approx(0.5 * (fe.c_s + fe.c_l))


def test_params_table_stacks_rows():
    mats = _materials()[:2]
    tab = en.thermo_params_table(mats)
    assert tab.shape == (2, en.N_THERMO)
    assert np.array_equal(tab[1], en.thermo_params(mats[1]))
