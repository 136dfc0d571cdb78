"""Single terms on a lattice against analytic rates (tests/terms/harness.py)."""

import math

import numpy as np
import pytest

from sph_server.heat.enthalpy import enthalpy_from_temperature
from sph_server.heat.heat_conduction import thermal_fields
from tests.terms.harness import interior, lattice, rates_of, set_temperature

DX = 2.0e-5


def _solid_block(conduction):
    n = 10
    return lattice({"dim": 3, "material": "iron",
                    "physics": {"fluid": False, "heat_conduction": True, "gravity": False},
                    "solver": {"dx": DX, "conduction": conduction},
                    "box": [{"kind": "solid", "lower": [0, 0, 0], "upper": [n * DX] * 3,
                             "temperature": 400.0}]})


def _k_and_slope(sim, T):
    """k(T) (W/(m K)) of iron and dk/dT by a central difference of the model's own k(T)."""
    par = sim.params_table
    out = {}
    for dT in (-0.5, 0.0, 0.5):
        h = np.array([enthalpy_from_temperature(float(t + dT), par[0]) for t in T])
        Tk, k, c = np.empty_like(h), np.empty_like(h), np.empty_like(h)
        thermal_fields(h, np.zeros(h.size, dtype=np.int8), par, Tk, k, c)
        out[dT] = k
    return out[0.0], (out[0.5] - out[-0.5]) / 1.0


@pytest.mark.parametrize("conduction", ["cleary_monaghan", "corrected"])
def test_conduction_of_a_linear_field_is_the_flux_divergence(conduction):
    """T = T0 + G x: rho dh/dt = d/dx(k dT/dx) = k'(T) G^2 in the bulk (0 for constant k)."""
    sim = _solid_block(conduction)
    x = sim.particles.x[:, 0]
    G = 2.0e6  # K/m: 40 K per particle row, 400 K across the block
    T = 400.0 + G * (x - x.min())
    set_temperature(sim, T)
    dh = rates_of(sim, "conduction").dh
    k, dk = _k_and_slope(sim, T)
    want = dk * G ** 2 / sim.particles.rho
    bulk = interior(sim, 2.6 * sim.h)
    assert np.count_nonzero(bulk) >= 8
    scale = k[bulk] * G / (sim.h * sim.particles.rho[bulk])  # one flux over one h
    err = np.abs(dh[bulk] - want[bulk]) / scale
    assert err.max() < 0.02, err.max()


@pytest.mark.parametrize("conduction", ["cleary_monaghan", "corrected"])
def test_conduction_of_a_quadratic_field_is_its_laplacian(conduction):
    """T = T0 + A (x^2 + y^2 + z^2 about the centre): rho dh/dt = k 6A + k'(T) |grad T|^2."""
    sim = _solid_block(conduction)
    x = sim.particles.x
    c = 0.5 * (x.min(axis=0) + x.max(axis=0))
    # K/m^2: 0.03 K over the block, so that k(T) is constant to 2e-6 and the k' |grad T|^2
    # part (which the harmonic mean of k_i, k_j carries to ~10 % only) is 1e-3 of the rate
    A = 1.0e9
    r2 = np.sum((x - c) ** 2, axis=1)
    T = 500.0 + A * r2
    set_temperature(sim, T)
    dh = rates_of(sim, "conduction").dh
    k, dk = _k_and_slope(sim, T)
    rho = sim.particles.rho
    want = (6.0 * A * k + dk * 4.0 * A ** 2 * r2) / rho
    bulk = interior(sim, 2.6 * sim.h)
    rel = np.abs(dh[bulk] / want[bulk] - 1.0)
    # cleary_monaghan: Brookshaw's sum on an h = 1.3 dx lattice gives 0.978 of the Laplacian
    # (the bulk factor in sph_server.heat.heat_conduction); corrected: its normalisation makes the
    # isotropic part of a quadratic exact on the particles as they lie (measured 0.9994)
    tol = 0.005 if conduction == "corrected" else 0.03
    assert rel.max() < tol, rel.max()
    assert np.all(np.sign(dh[bulk]) == 1.0)


def test_fluid_pressure_gradient_is_minus_grad_p_over_rho():
    """rho = rho0 (1 + eps z / L) at rest: the WCSPH momentum term gives a = -grad p / rho with
    the Tait p(rho), and no lateral force; continuity gives drho = 0 (v = 0)."""
    n, rho0, c0, gamma = 10, 1000.0, 20.0, 7.0
    L = n * DX
    sim = lattice({"dim": 3,
                   "physics": {"fluid": True, "gravity": False, "artificial_viscosity": False},
                   "fluid": {"rho0": rho0, "c0": c0, "gamma": gamma},
                   "solver": {"dx": DX},
                   "box": [{"kind": "fluid", "lower": [0, 0, 0], "upper": [L] * 3}]})
    p = sim.particles
    eps = 1.0e-3
    p.rho[:] = rho0 * (1.0 + eps * p.x[:, 2] / L)
    sim.refresh()
    r = rates_of(sim, "fluid")
    B = rho0 * c0 ** 2 / gamma
    dp_dz = B * gamma * (p.rho / rho0) ** (gamma - 1.0) * eps / L
    want = -dp_dz / p.rho
    bulk = interior(sim, 2.6 * sim.h)
    assert np.count_nonzero(bulk) >= 8
    rel = np.abs(r.a[bulk, 2] / want[bulk] - 1.0)
    # the kernel gradient's lattice sum at h = 1.3 dx carries 0.977 of a linear field's slope
    assert rel.max() < 0.03, rel.max()
    assert np.abs(r.a[bulk, :2]).max() < 1e-6 * np.abs(want[bulk]).max()
    assert np.abs(r.drho).max() == 0.0
    assert not math.isnan(float(r.a.sum()))
