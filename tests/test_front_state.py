"""benchmarks/front_state.py against a synthetic frame whose front is known by construction: a
quarter plate on a cubic lattice (x, y > 0, z < 0) with a pit at the beam axis wider than the
beam; the floor's particles within R_EV of the axis evaporate with a power Q_s put through the code's own eq. 5 and eq. 2
(``sph_server.surface.recoil.surface_state``), so the tool must invert eq. 2 to get Q_s back;
and the per-step time means of the hook's records against hand sums."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from front_state import evaporation_power, front_of_frame, time_means  # noqa: E402

from sph_server.base.materials import load_material  # noqa: E402
from sph_server.heat.enthalpy import H_EV0, thermo_params  # noqa: E402
from sph_server.surface.recoil import surface_state  # noqa: E402

DX = 50e-6
R_SPOT = 150e-6
PIT_R, PIT_D = 250e-6, 100e-6   # the pit: r < PIT_R, z > -PIT_D removed (two layers)
R_EV = 80e-6                    # the floor evaporates within R_EV of the axis
Q_I = 5.0                       # W, Q_s of each evaporating particle
Q_SRC = 2.0e9                   # W/kg, laser source of every beam surface particle
DH = 2.0e5                      # J/kg below h_ev0 of the non-evaporating beam particles


def frame():
    mat = load_material("iron")
    h_ev0 = float(thermo_params(mat)[H_EV0])
    n = 14
    g = (np.arange(n) + 0.5) * DX
    x = np.array(np.meshgrid(g, g, -g, indexing="ij")).reshape(3, -1).T
    r = np.hypot(x[:, 0], x[:, 1])
    x = x[~((r < PIT_R) & (x[:, 2] > -PIT_D))]
    r = np.hypot(x[:, 0], x[:, 1])
    k = x.shape[0]
    floor = (r < R_EV) & np.isclose(x[:, 2], -PIT_D - DX / 2)
    top = (r >= R_EV) & (r < R_SPOT) & np.isclose(x[:, 2], -PIT_D - DX / 2)
    T_s, p_s, _ = surface_state(np.full(int(floor.sum()), Q_I), DX * DX, mat, 101325.0)
    d = {"x": x, "v": np.zeros((k, 3)), "m": np.full(k, 7874.0 * DX ** 3), "T": np.full(k, 300.0),
         "kind": np.zeros(k, np.int32), "h": np.full(k, h_ev0 - DH), "q_source": np.zeros(k),
         "p_recoil": np.zeros(k), "p_evap": np.zeros(k), "T_surface": np.zeros(k), "t": 1e-4}
    d["p_evap"][floor] = p_s
    d["T_surface"][floor] = T_s
    d["p_recoil"][floor] = p_s          # each source's force on itself, straight down
    d["h"][floor] = h_ev0
    d["T"][floor] = mat.T_vap
    d["q_source"][floor | top] = Q_SRC
    d["v"][floor, 2] = -2.0
    return d, floor, top, h_ev0, mat, p_s


def test_front_of_a_pit():
    d, floor, top, h_ev0, mat, p_s = frame()
    fs = front_of_frame(d, dx=DX, support=2 * 1.3 * DX, r_spot=R_SPOT, h_ev0=h_ev0, H_v=mat.H_v,
                        m_v=mat.m_v, factor=4, tip=1.0)
    nf = int(floor.sum())
    assert nf == 3   # (25, 25), (75, 25), (25, 75) µm: r < 80 µm
    # the beam set and the tip (1 dx): the floor within r_spot, the evaporating part and the rest
    assert fs.tip.n == fs.beam.n == nf + int(top.sum()) == 8
    assert fs.tip.z_min == pytest.approx(-PIT_D - DX / 2)
    assert fs.tip.frac_evap == pytest.approx(nf / 8) and fs.tip.frac_recoil == pytest.approx(nf / 8)
    F = 4 * float(p_s.sum()) * DX * DX
    assert fs.tip.F_N == pytest.approx(F, rel=1e-12)
    assert fs.tip.Fz_N == pytest.approx(F, rel=1e-6)     # the floor's normal is vertical
    assert fs.tip.Qs_W == pytest.approx(4 * nf * Q_I, rel=1e-9)   # eq. 2 inverted
    assert fs.Qs_total_W == pytest.approx(4 * nf * Q_I, rel=1e-9)
    m = 7874.0 * DX ** 3
    assert fs.beam.P_W == pytest.approx(4 * fs.beam.n * Q_SRC * m, rel=1e-12)
    assert fs.tip.Ts_mean == pytest.approx(float(np.mean(d["T_surface"][floor])))
    # the floor's other particles are DH below h_ev0 and heated at Q_SRC: t_ev = DH / Q_SRC
    assert fs.beam.t_ev_s == pytest.approx(DH / Q_SRC, rel=1e-12)
    assert fs.tip.vz_mean == pytest.approx(-2.0 * nf / 8)
    assert fs.tip.dh_ev_kJkg == pytest.approx(-DH * 5 / 8 * 1e-3)


def test_evaporation_power_is_eq2_inverted():
    mat = load_material("iron")
    q = np.array([0.5, 5.0, 50.0])
    T_s, p_s, ok = surface_state(q, DX * DX, mat, 101325.0)
    assert ok.all()
    np.testing.assert_allclose(evaporation_power(p_s, T_s, DX * DX, mat.H_v, mat.m_v), q, rtol=1e-9)
    assert evaporation_power(np.array([0.0]), np.array([0.0]), DX * DX, mat.H_v, mat.m_v)[0] == 0.0


def test_time_means_of_the_step_records():
    # columns t, dt, steps, n_real, n_sources, F, Fz, Qs, P, n_plateau; step 1 evaluated twice
    # (its last evaluation counts), steps 0-2 last 1, 3 and 2 µs (the last: its dt)
    ev = np.array([[0.0, 1e-6, 0, 10, 0, 0.0, 0.0, 0.0, 100.0, 0],
                   [1e-6, 1e-6, 1, 10, 9, 9.0, 9.0, 9.0, 100.0, 9],
                   [1e-6, 1e-6, 1, 10, 1, 2.0, 1.0, 10.0, 200.0, 1],
                   [4e-6, 2e-6, 2, 10, 0, 0.0, 0.0, 0.0, 100.0, 0]])
    m = time_means(ev, np.array([0.0, 1e-5]), factor=4)
    W = 6e-6
    assert m["F_N"][0] == pytest.approx(4 * 2.0 * 3e-6 / W)
    assert m["Fz_N"][0] == pytest.approx(4 * 1.0 * 3e-6 / W)
    assert m["Qs_W"][0] == pytest.approx(4 * 10.0 * 3e-6 / W)
    assert m["P_W"][0] == pytest.approx(4 * (100e-6 + 200 * 3e-6 + 100 * 2e-6) / W)
    assert m["f_any"][0] == pytest.approx(0.5)
    assert m["steps"][0] == 3
