"""CSF surface tension (sph_server.surface.surface_tension) against analytic references.

* curvature of a disc (2D) and a ball (3D) of particles: kappa = 1/R and 2/R;
* static 2D drop: pressure jump against Laplace, dp = sigma / R;
* oscillating 2D drop, mode n = 2: period against Rayleigh/Lamb,
  omega^2 = n (n^2 - 1) sigma / (rho R^3) (physics_data.md sect. 4e, 2-D rod, no outer fluid).

Drops are built from concentric rings of spacing dx (a smooth surface; a lattice cut to a
circle has a staircase surface whose curvature is not 1/R at the particle scale).
Units: SI, rho = 1000 kg/m^3, sigma = 1 N/m, R = 1 mm, capillary time
t_c = sqrt(rho R^3 / sigma) = 1 ms.
"""

import math

import numpy as np
import pytest

from sph_server.base import particles as P
from sph_server.base.neighbours import build_cell_list
from sph_server.base.scene import scene_from_dict
from sph_server.solver.simulation import Simulation
from sph_server.surface.surface_tension import (SurfaceTensionCSF, colour_gradient,
                                        surface_curvature, surface_tension_coefficient)
from sph_server.base.kernels import kernel_sigma, WENDLAND_C2

RHO, SIGMA, R = 1000.0, 1.0, 1.0e-3


def ring_disc(radius, dx):
    """Particles on concentric rings k dx (k = 0 ... while k dx < radius), (n, 2) m."""
    pts = [np.zeros((1, 2))]
    k = 1
    while k * dx < radius:
        r = k * dx
        m = int(round(2 * math.pi * r / dx))
        th = np.arange(m) * 2 * math.pi / m + 0.5 * k
        pts.append(np.c_[r * np.cos(th), r * np.sin(th)])
        k += 1
    return np.concatenate(pts)


def shell_ball(radius, dx):
    """Particles on spherical shells k dx (Fibonacci points), (n, 3) m."""
    pts = [np.zeros((1, 3))]
    k = 1
    golden = math.pi * (3.0 - math.sqrt(5.0))
    while k * dx < radius:
        r = k * dx
        m = max(int(round(4 * math.pi * r * r / (dx * dx))), 4)
        i = np.arange(m) + 0.5
        z = 1.0 - 2.0 * i / m
        rho = np.sqrt(1.0 - z * z)
        phi = golden * i + k
        pts.append(r * np.c_[rho * np.cos(phi), rho * np.sin(phi), z])
        k += 1
    return np.concatenate(pts)


def drop_simulation(x, dx, nu, c0=10.0, v=None):
    """A free 2D drop of particles x (n, 2) in a WCSPH simulation (no gravity)."""
    doc = dict(name="drop", dim=2, end_time=1.0,
               physics=dict(gravity=False, artificial_viscosity=False,
                            laminar_viscosity=True, delta_sph=True),
               fluid=dict(rho0=RHO, c0=c0, nu=nu), solver=dict(dx=dx),
               box=[dict(kind="fluid", lower=[-R, -R], upper=[R, R])])
    sim = Simulation.from_scene(scene_from_dict(doc))
    sim.delete_particles(np.ones(sim.particles.n, dtype=bool))
    sim.add_particles(x, m=RHO * dx * dx, rho=RHO, kind=P.KIND_MATTER,
                      phase=P.PHASE_LIQUID, T=300.0, volume0=dx * dx,
                      v=0.0 if v is None else v)
    # the core evaluates the first rates before it rebuilds the neighbour list after
    # add_particles (reported); rebuild now so that the first step sees the new particles
    sim._rebuild_neighbours()
    sim.register_term(SurfaceTensionCSF(SIGMA, marangoni=False))
    return sim


def curvature_of(x, dx, dim):
    h = 1.3 * dx
    sig = kernel_sigma(h, dim, WENDLAND_C2)
    start, idx = build_cell_list(x, 2 * h)
    n = x.shape[0]
    active = np.ones(n, dtype=np.int8)
    m = np.full(n, RHO * dx ** dim)
    rho = np.full(n, RHO)
    nvec = np.zeros((n, dim))
    colour_gradient(x, m, rho, active, start, idx, h, WENDLAND_C2, sig, nvec)
    kappa = np.zeros(n)
    rel = np.zeros(n, dtype=np.int8)
    surface_curvature(x, m, rho, active, nvec, start, idx, h, WENDLAND_C2, sig, 0.1, kappa, rel)
    return kappa, rel.view(bool), nvec


def test_sigma_of_T_linear_and_clipped():
    st = SurfaceTensionCSF(1.92, -3.97e-4, 1811.0, sigma_min=0.1)
    assert st.sigma_of_T(1811.0) == pytest.approx(1.92)
    assert st.sigma_of_T(2811.0) == pytest.approx(1.92 - 0.397)
    assert st.sigma_of_T(1e5) == pytest.approx(0.1)  # clipped, never negative
    assert surface_tension_coefficient(2000.0, 1.92, -3.97e-4, 1811.0, 0.0) == pytest.approx(
        1.92 - 3.97e-4 * 189.0)


def test_from_material_uses_iron_data():
    from sph_server.base.materials import load_material

    fe = load_material("iron")
    st = SurfaceTensionCSF.from_material(fe, marangoni=True)
    assert (st.sigma_m, st.dsigma_dT, st.T_m) == (fe.sigma_m, fe.dsigma_dT, fe.T_solidus)


def test_bad_parameters_are_named():
    with pytest.raises(ValueError, match="sigma_m"):
        SurfaceTensionCSF(0.0)
    with pytest.raises(ValueError, match="dsigma_dT"):
        SurfaceTensionCSF(1.0, float("nan"))


@pytest.mark.validation
def test_curvature_of_disc_is_one_over_R():
    dx = R / 15
    x = ring_disc(R + 0.5 * dx, dx)
    kappa, rel, nvec = curvature_of(x, dx, 2)
    r = np.hypot(x[:, 0], x[:, 1])
    outer = r > R - 0.25 * dx
    assert np.all(rel[outer])  # the outer ring is reliable ...
    assert not np.any(rel[r < R - 3 * dx])  # ... the bulk is not
    kr = kappa[outer] * R
    assert abs(kr.mean() - 1.0) < 0.03 and kr.std() < 0.05
    # the normal points into the liquid
    assert np.all(np.einsum("ij,ij->i", nvec[outer], x[outer]) < 0)


@pytest.mark.validation
def test_curvature_of_ball_is_two_over_R():
    dx = R / 8
    x = shell_ball(R + 0.5 * dx, dx)
    kappa, rel, _ = curvature_of(x, dx, 3)
    r = np.linalg.norm(x, axis=1)
    outer = r > R - 0.25 * dx
    kr = kappa[outer] * R
    # Fibonacci shells are less regular than rings: 8 % on the mean, 20 % spread
    assert abs(kr.mean() - 2.0) < 0.16 and kr.std() < 0.4


@pytest.mark.validation
def test_static_drop_pressure_jump_matches_laplace():
    """2D drop at rest: interior pressure vs sigma / R after ~6 capillary times.

    R is the area-equivalent radius sqrt(N dx^2 / pi) (where the one-sided colour is 1/2,
    half a spacing beyond the outer ring).  Tolerance 10 %: measured +0.3 % at R/dx = 12, +0.5 % at 15 (mean of t = 4 and 5 t_c).
    (the slow viscous settling still moves it by a few per cent between samples).
    """
    dx = R / 12
    x = ring_disc(R + 0.5 * dx, dx)
    r_eq = math.sqrt(x.shape[0] / math.pi) * dx
    sim = drop_simulation(x, dx, nu=3e-4)
    tc = math.sqrt(RHO * r_eq ** 3 / SIGMA)
    samples = []
    for t in (4.0, 5.0):
        sim.advance_to(t * tc)
        p = sim.particles
        r = np.hypot(p.x[:, 0], p.x[:, 1])
        samples.append(p.p[r < 0.5 * r_eq].mean())
    dp = float(np.mean(samples))
    laplace = SIGMA / r_eq
    assert abs(dp / laplace - 1.0) < 0.10, (dp, laplace)
    assert np.all(np.isfinite(sim.particles.v))


def _deformation_run(n_periods):
    """Mode-2 drop from the linear potential flow v = A (x, -y); returns (t, D, T)."""
    dx = R / 12
    x = ring_disc(R + 0.5 * dx, dx)
    r_eq = math.sqrt(x.shape[0] / math.pi) * dx
    omega = math.sqrt(6.0 * SIGMA / (RHO * r_eq ** 3))  # n = 2: n (n^2 - 1) = 6
    amp = 0.05 * omega  # deformation amplitude ~5 % of R
    sim = drop_simulation(x, dx, nu=1e-4, v=np.c_[amp * x[:, 0], -amp * x[:, 1]])
    period = 2 * math.pi / omega
    ts, ds = [], []
    while sim.t < n_periods * period:
        sim.step()
        p = sim.particles
        ts.append(sim.t)
        ds.append(float(np.mean(p.x[:, 0] ** 2 - p.x[:, 1] ** 2)))
    return np.array(ts), np.array(ds), period


def _crossings(ts, ds):
    k = np.flatnonzero(ds[1:-1] * ds[2:] < 0) + 1
    return ts[k] - ds[k] * (ts[k + 1] - ts[k]) / (ds[k + 1] - ds[k])


@pytest.mark.validation
def test_oscillating_drop_half_period():
    """Fast version: the deformation changes sign at T/2 (Rayleigh, 2-D, n = 2), 5 %.

    Measured 0.497 T at R/dx = 12, 0.500 T at 15 with Ohnesorge number 0.1 (the viscous shift of the
    period, sqrt(1 - (4 nu / (R^2 omega))^2), is 1.3 %)."""
    ts, ds, period = _deformation_run(0.65)
    assert ds[len(ds) // 3] > 0  # stretched along x first
    zc = _crossings(ts, ds)
    assert zc.shape[0] == 1
    assert abs(zc[0] / period - 0.5) < 0.025


@pytest.mark.slow
@pytest.mark.validation
def test_oscillating_drop_periods():
    """Four zero crossings at k T/2 within 4 %; the amplitude decays (viscosity)."""
    ts, ds, period = _deformation_run(2.2)
    zc = _crossings(ts, ds) / period
    assert zc.shape[0] == 4
    assert np.all(np.abs(zc - 0.5 * np.arange(1, 5)) < 0.04 * np.arange(1, 5) * 0.5 + 0.02)
    first = np.abs(ds[ts < period]).max()
    last = np.abs(ds[ts > 1.5 * period]).max()
    assert last < first


@pytest.mark.parametrize("seed", range(6))
def test_two_particle_drop_has_no_curvature_and_stays_finite(seed):
    """A drop of two particles (seen in the spot weld at 0.85 ms: melt that ran off the plate)
    gives a rank-deficient tangent moment matrix whose entries are rounding noise of either
    sign; its curvature is not resolved and must be 0, not 0/0 = NaN."""
    from sph_server.surface.surface_tension import csf_accelerations, surface_curvature

    h = 6.5e-5
    rng = np.random.default_rng(seed)
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    x = np.array([[0.0, 0.0, 0.0], 0.18 * h * d]) + rng.uniform(-1e-3, 1e-3, 3)
    m = np.full(2, 9.84e-10)
    rho = np.array([7751.2, 7982.2])
    T = np.full(2, 1811.0)
    act = np.ones(2, dtype=np.int8)
    ns, ni = np.array([0, 1, 2]), np.array([1, 0], dtype=np.int32)
    sig = kernel_sigma(h, 3, WENDLAND_C2)
    nv = np.zeros((2, 3))
    colour_gradient(x, m, rho, act, ns, ni, h, WENDLAND_C2, sig, nv)
    kap, rel = np.zeros(2), np.zeros(2, dtype=np.int8)
    surface_curvature(x, m, rho, act, nv, ns, ni, h, WENDLAND_C2, sig, 0.1, kap, rel)
    assert np.all(kap == 0.0), kap
    a, kb = np.zeros((2, 3)), np.zeros(2)
    csf_accelerations(x, m, rho, T, act, nv, kap, rel, ns, ni, h, WENDLAND_C2, sig, 1.8, -4e-4,
                      1811.0, 0.0, True, a, kb)
    assert np.isfinite(a).all() and np.isfinite(kb).all()
