"""Marangoni (thermocapillary) force of sph_server.surface.surface_tension.

A liquid layer of depth H on a no-slip wall, between two side walls, with an imposed
temperature T = T0 + G (x - L/2) and sigma(T) = sigma_m + dsigma_dT (T - T0): the surface
carries the shear stress tau = dsigma/dx = dsigma_dT G (physics_data.md sect. 4e).

* force level: the Marangoni force integrated over the depth equals tau (the one-sided
  delta function 2 |n| of the module docstring), with no normal component on a flat
  surface, and no tangential force without Marangoni;
* flow: away from the side walls, the start-up flow of an open layer under a suddenly
  applied surface stress (no pressure gradient: without gravity the return flow needs the
  surface to deform, which takes ~100 H^2/nu here),
  u(y, t) = (tau/mu) [y - sum_n 8H/((2n+1)^2 pi^2) (-1)^n sin(l_n y) exp(-l_n^2 nu t)],
  l_n = (2n+1) pi / (2H), the separation-of-variables solution of u_t = nu u_yy with
  u(0) = 0, mu u_y(H) = tau, u(y, 0) = 0; it tends to the Couette-like tau y / mu.
"""

import math

import numpy as np
import pytest

from sph_server.base.scene import scene_from_dict
from sph_server.solver.simulation import Simulation
from sph_server.surface.surface_tension import SurfaceTensionCSF

H = 1.0e-3
L = 6.0 * H
RHO, NU = 1000.0, 1.0e-3
MU = RHO * NU
TAU = 4.0  # N/m^2
DSIGMA_DT = -1.0e-3  # N/(m K)
G = TAU / DSIGMA_DT  # K/m: hot at x = 0, cold at x = L, flow towards +x
T0 = 300.0


class ImposedTemperature:
    """Test fixture term: holds T = T0 + G (x - L/2) on every particle (Lagrangian T
    would be advected; the imposed field keeps dT/dx = G exactly)."""

    name = "imposed_temperature"

    def add_rates(self, sim, a, dh):
        p = sim.particles
        p.T[:] = T0 + G * (p.x[:, 0] - 0.5 * L)


def layer_simulation(n_h=10, marangoni=True, sigma_m=2.0):
    dx = H / n_h
    w = 3 * dx
    doc = dict(name="marangoni_layer", dim=2, end_time=1.0,
               physics=dict(gravity=False, artificial_viscosity=False,
                            laminar_viscosity=True, no_slip_walls=True, delta_sph=True),
               fluid=dict(rho0=RHO, c0=10.0, nu=NU), solver=dict(dx=dx),
               box=[dict(kind="fluid", lower=[0.0, 0.0], upper=[L, H]),
                    dict(kind="wall", lower=[-w, -w], upper=[L + w, H],
                         cut_lower=[0.0, 0.0], cut_upper=[L, H + 2 * w])])
    sim = Simulation.from_scene(scene_from_dict(doc))
    sim.register_term(ImposedTemperature())
    st = SurfaceTensionCSF(sigma_m, DSIGMA_DT, T0, marangoni=marangoni)
    sim.register_term(st)
    return sim, st


def u_open_layer(y, t, nterms=200):
    """Start-up velocity (m/s) of the open layer at heights y (m) and time t (s)."""
    s = np.array(y, dtype=np.float64)
    out = s.copy()
    for n in range(nterms):
        lam = (2 * n + 1) * math.pi / (2 * H)
        out -= (8 * H / ((2 * n + 1) ** 2 * math.pi ** 2) * (-1) ** n * np.sin(lam * s)
                * np.exp(-lam * lam * NU * t))
    return TAU / MU * out


def test_open_layer_reference_limits():
    y = np.linspace(0, H, 11)
    assert np.allclose(u_open_layer(y, 0.0), 0.0, atol=2e-3 * TAU * H / MU)
    assert np.allclose(u_open_layer(y, 50 * H * H / NU), TAU * y / MU)


@pytest.mark.validation
def test_marangoni_traction_equals_dsigma_dx():
    sim, st = layer_simulation()
    p = sim.particles
    ImposedTemperature().add_rates(sim, None, None)
    acc = st.compute(sim)
    centre = (np.abs(p.x[:, 0] - 0.5 * L) < H) & sim.mobile.view(bool)
    per_length = 2 * H
    fx = float(np.sum(p.m[centre] * acc[centre, 0])) / per_length
    fy = float(np.sum(p.m[centre] * acc[centre, 1])) / per_length
    # 0.974 tau measured on the lattice (the discrete one-sided delta sums to 0.487)
    assert abs(fx / TAU - 1.0) < 0.05, fx
    assert abs(fy) < 1e-6 * TAU  # flat surface: no curvature force
    sim2, st2 = layer_simulation(marangoni=False)
    ImposedTemperature().add_rates(sim2, None, None)
    acc2 = st2.compute(sim2)
    assert np.max(np.abs(acc2[:, 0])) < 1e-9 * np.max(np.abs(acc[:, 0]))


@pytest.mark.validation
def test_marangoni_startup_flow_matches_analytic():
    """u(y) in the central column at t = 0.5 and 1.0 H^2/nu within 10 % of tau H / mu
    (measured: 0.06 at 1.0, dx = H/10); the flow runs from hot to cold (dsigma/dT < 0)."""
    sim, _ = layer_simulation()
    p = sim.particles
    n_h = 10
    dx = H / n_h
    scale = TAU * H / MU
    for t_star in (0.5, 1.0):
        sim.advance_to(t_star * H * H / NU)
        mob = sim.mobile.view(bool)
        col = mob & (np.abs(p.x[:, 0] - 0.5 * L) < H)
        y, u = p.x[col, 1], p.v[col, 0]
        layer = np.round(y / dx - 0.5).astype(int)
        u_sph = np.array([u[layer == j].mean() for j in range(n_h)])
        u_ref = np.array([u_open_layer(y[layer == j], sim.t).mean() for j in range(n_h)])
        assert np.all(u_sph[1:] > 0)
        err = np.max(np.abs(u_sph - u_ref)) / scale
        assert err < 0.10, (t_star, err, u_sph / scale, u_ref / scale)
    assert np.all(np.isfinite(p.v))
