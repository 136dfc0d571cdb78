"""Heat conduction (Cleary & Monaghan 1999) against analytic solutions, through the whole
solver (scene -> Simulation -> integrator), constant-property iron (k = 50 W/(m K))."""

import math
from pathlib import Path

import numpy as np
import pytest

from sph_server.heat.enthalpy import enthalpy_from_temperature
from sph_server.heat.heat_conduction import heat_rates
from sph_server.base.kernels import WENDLAND_C2, kernel_sigma
from sph_server.base.neighbours import build_cell_list
from sph_server.run.output import read_checkpoint
from sph_server.run import run_scene
from sph_server.base.scene import scene_from_dict
from sph_server.solver.simulation import Simulation

ROOT = Path(__file__).resolve().parents[2]
MATERIAL = str(ROOT / "scenes" / "materials" / "iron_constant_k.toml")
K, RHO, C = 50.0, 7874.0, 830.0
E1, E2 = np.empty(0), np.empty((0, 0))  # no surface planes: the plain [CM99] sum
ALPHA = K / (RHO * C)


def _gaussian_scene(dim, dx, half, t_end, h_over_dx):
    lo, hi = [-half] * dim, [half] * dim
    return scene_from_dict({
        "name": "gauss", "dim": dim, "end_time": t_end, "material": MATERIAL,
        "physics": {"fluid": False, "heat_conduction": True, "gravity": False},
        "solver": {"dx": dx, "diffusion_factor": 0.1, "h_over_dx": h_over_dx},
        "box": [{"kind": "solid", "lower": lo, "upper": hi, "temperature": 300.0}],
    })


def _gaussian_error(dim, n_across, h_over_dx=2.0, half=0.5e-3, r0=0.1e-3, amp=100.0):
    """Relative L2 error of a Gaussian pulse after its width has grown by sqrt(2).

    Exact: T - 300 = amp (t0/(t0+t))^(dim/2) exp(-r^2 / (4 alpha (t0 + t))),
    4 alpha t0 = r0^2 (Carslaw & Jaeger 1959, sect. 10.2, instantaneous source).
    """
    t0 = r0 ** 2 / (4 * ALPHA)
    dx = 2 * half / n_across
    sim = Simulation.from_scene(_gaussian_scene(dim, dx, half, t0, h_over_dx))
    p = sim.particles
    r2 = np.sum(p.x ** 2, axis=1)
    T_init = 300.0 + amp * np.exp(-r2 / r0 ** 2)
    prm = sim.params_table[0]
    p.h[:] = [enthalpy_from_temperature(T, prm) for T in T_init]
    sim.refresh()
    sim.advance_to(t0)
    exact = 300.0 + amp * 0.5 ** (dim / 2) * np.exp(-r2 / (4 * ALPHA * 2 * t0))
    return math.sqrt(np.mean((p.T - exact) ** 2)) / amp, sim


@pytest.mark.validation
def test_gaussian_pulse_2d_converges():
    """2D pulse at h/dx = 2: the error falls at an observed order >= 1.5 (measured 2.0,
    1.8).  At h/dx = 1.3 the error stalls near 0.09 % instead: the lattice's second
    kernel moment is 0.974 there, not 1 (test_kernels), a bias of the discrete
    Laplacian that only a larger h/dx removes; the test pins that too."""
    errs = [_gaussian_error(2, n)[0] for n in (40, 80, 160)]
    orders = [math.log2(errs[i] / errs[i + 1]) for i in range(2)]
    print("2D Gaussian pulse (h/dx = 2) relative L2 errors", errs, "observed orders", orders)
    assert errs[-1] < 3e-4
    assert min(orders) > 1.5
    err13 = _gaussian_error(2, 80, h_over_dx=1.3)[0]
    print("2D Gaussian pulse (h/dx = 1.3, 80 across) relative L2 error", err13)
    assert err13 < 2e-3


@pytest.mark.slow
@pytest.mark.validation
def test_gaussian_pulse_3d_converges():
    errs = [_gaussian_error(3, n, half=0.4e-3)[0] for n in (16, 32)]
    order = math.log2(errs[0] / errs[1])
    print("3D Gaussian pulse relative L2 errors", errs, "observed order", order)
    assert errs[-1] < 1e-2
    assert order > 1.5


def _slab_exact(x, t, L=1e-3, T0=300.0, T1=400.0, T2=300.0, nterms=4000):
    n = np.arange(1, nterms)
    b = 2 * ((T0 - T1) * (1 - (-1.0) ** n) - (T2 - T1) * (-1.0) ** (n + 1)) / (n * np.pi)
    modes = np.sin(np.outer(x, n) * np.pi / L) * np.exp(-ALPHA * n ** 2 * np.pi ** 2 * t / L ** 2)
    return T1 + (T2 - T1) * x / L + modes @ b


def _slab_error(n_across, t_end, L=1e-3):
    dx = L / n_across
    w = 3 * dx
    doc = {
        "name": "slab", "dim": 2, "end_time": t_end, "material": MATERIAL,
        "physics": {"fluid": False, "heat_conduction": True, "gravity": False},
        "solver": {"dx": dx},
        "box": [
            {"kind": "solid", "lower": [0.0, 0.0], "upper": [L, 2 * L], "temperature": 300.0},
            {"kind": "wall", "lower": [-w, 0.0], "upper": [0.0, 2 * L], "temperature": 400.0,
             "heat": "fixed", "density": RHO},
            {"kind": "wall", "lower": [L, 0.0], "upper": [L + w, 2 * L], "temperature": 300.0,
             "heat": "fixed", "density": RHO},
        ],
    }
    sim = Simulation.from_scene(scene_from_dict(doc))
    sim.advance_to(t_end)
    p = sim.particles
    mid = (np.abs(p.x[:, 1] - L) < 0.5 * dx + 1e-12) & (p.heat_bc == 0)
    return np.max(np.abs(p.T[mid] - _slab_exact(p.x[mid, 0], t_end))) / 100.0


@pytest.mark.validation
def test_slab_between_fixed_temperatures_converges():
    """1D slab, walls held at 400 K and 300 K: error falls with resolution.

    With the default ``conduction = "corrected"`` the held particles show the free field
    extrapolated through the wall value (``sph_server.fluid.boundary.wall_temperatures``):
    measured 0.32 %, 0.079 %, 0.021 % (order 2.0, 1.9).  The plain sum, whose isothermal
    wall is its particles' temperature, puts the Dirichlet surface about a spacing inside
    the wall: first order (``conduction = "cleary_monaghan"``)."""
    t_end = 0.15 * (1e-3) ** 2 / ALPHA
    errs = [_slab_error(n, t_end) for n in (10, 20, 40)]
    orders = [math.log2(errs[i] / errs[i + 1]) for i in range(2)]
    print("slab max errors / (T1 - T2)", errs, "observed orders", orders)
    assert errs[-1] < 0.03
    assert min(orders) > 0.8
    assert errs[-1] < 1e-3 and min(orders) > 1.5   # the extrapolated wall (corrected sum)


def test_slab_scene_runs_end_to_end(tmp_path):
    summary = run_scene(ROOT / "scenes" / "heat_conduction_slab.toml", tmp_path)
    assert summary["steps"] > 0 and summary["stability"]["rejected_steps"] == 0
    assert summary["stability"]["governing"]["diffusion"] > 0
    assert (tmp_path / "particles.pvd").exists()
    assert len(list((tmp_path / "frames").glob("*.vtu"))) == summary["frames"] == 5
    state, meta = read_checkpoint(tmp_path / "checkpoint.npz")
    T, bc, x = state["particle_T"], state["particle_heat_bc"], state["particle_x"]
    assert np.all(T[bc == 1] == np.where(x[bc == 1, 0] < 0, 400.0, 300.0))  # walls held
    mid = (np.abs(x[:, 1] - 1e-3) < 2.5e-5 + 1e-12) & (bc == 0)
    err = np.max(np.abs(T[mid] - _slab_exact(x[mid, 0], summary["sim_time_s"])))
    assert err < 6.0  # K, of a 100 K difference, at L/20 (first-order wall, see above)
    assert err < 0.5  # K: the extrapolated wall of the corrected sum (default)
    # heat flows in from the hot wall: enthalpy grows
    assert summary["energy"]["enthalpy_gain_J"] > 0


def test_pair_term_is_symmetric_and_conserves_energy():
    """sum_i m_i dh_i = 0 between free particles (antisymmetric pair flux), and a
    harmonic-mean interface: with k_j -> 0 no heat crosses."""
    rng = np.random.default_rng(0)
    n, dx = 300, 1e-4
    x = rng.uniform(0, 15 * dx, size=(n, 2))
    h = 1.3 * dx
    m = np.full(n, RHO * dx * dx)
    rho = np.full(n, RHO)
    T = rng.uniform(300, 400, n)
    k = rng.uniform(20, 80, n)
    bc = np.zeros(n, dtype=np.int8)
    start, idx = build_cell_list(x, 2 * h)
    out = np.empty(n)
    heat_rates(x, m, rho, T, k, bc, E2, E1, E1, start, idx, h, WENDLAND_C2, kernel_sigma(h, 2, WENDLAND_C2), out)
    assert abs(np.sum(m * out)) < 1e-9 * np.sum(np.abs(m * out))
    k[: n // 2] = 0.0
    heat_rates(x, m, rho, T, k, bc, E2, E1, E1, start, idx, h, WENDLAND_C2, kernel_sigma(h, 2, WENDLAND_C2), out)
    assert np.all(out[: n // 2] == 0.0)


# ---------------------------------------------------------------------- boundary-consistent sum
def _half_space_lattice(n_side=12, h_over_dx=1.3):
    """3D lattice of unit spacing filling [0, n_side]^3 (free surfaces on every face)."""
    ax = np.arange(n_side) + 0.5
    g = np.meshgrid(ax, ax, ax, indexing="ij")
    x = np.stack([a.ravel() for a in g], axis=1)
    n = x.shape[0]
    h = h_over_dx
    start, idx = build_cell_list(x, 2 * h * 1.1)
    return x, np.ones(n), np.ones(n), np.zeros(n, dtype=np.int8), start, idx, h


def _planes(x, m, rho, bc, start, idx, h):
    from sph_server.heat.heat_conduction import surface_planes

    n = x.shape[0]
    pn, pd = np.empty((n, 3)), np.empty(n)
    surface_planes(x, m, rho, bc, start, idx, h, WENDLAND_C2, kernel_sigma(h, 3, WENDLAND_C2),
                   pn, pd)
    return pn, pd


def test_mirror_terms_make_the_surface_layers_conduct_as_the_bulk():
    """On a lattice, the sum with mirror terms takes the Laplacian of a quadratic along the
    top surface as the bulk does (0.979 at h = 1.3 dx, to 0.4 %; the plain sum gives the
    top layer 0.770), and a field linear in depth keeps every layer below the top one in
    balance (the heat a top-layer source puts in is carried down as in the bulk).  In the
    interior the two sums agree bit for bit."""
    x, m, rho, bc, start, idx, h = _half_space_lattice()
    sig = kernel_sigma(h, 3, WENDLAND_C2)
    pn, pd = _planes(x, m, rho, bc, start, idx, h)
    top = x[:, 2].max() + 0.5
    centre = (np.abs(x[:, 0] - 6.0) < 1) & (np.abs(x[:, 1] - 6.0) < 1)
    layer = [centre & (np.abs(x[:, 2] - (top - 0.5 - i)) < 0.1) for i in range(5)]
    k = np.ones(x.shape[0])

    def rate(T, planes):
        out = np.empty(x.shape[0])
        heat_rates(x, m, rho, T, k, bc, *(planes if planes else (E2, E1)), E1, start, idx, h,
                   WENDLAND_C2, sig, out)
        return out

    Tq = 0.5 * (x[:, 0] - 6.0) ** 2          # d2T/dx2 = 1, satisfies the insulated surface
    mir = [float(np.mean(rate(Tq, (pn, pd))[L])) for L in layer]
    cm = [float(np.mean(rate(Tq, None)[L])) for L in layer]
    bulk = cm[-1]
    print("tangential Laplacian by layer: mirror", mir, "plain", cm)
    assert bulk == pytest.approx(0.97890, abs=1e-4)
    assert cm[0] == pytest.approx(0.7704, abs=1e-3)
    # the flux weight f = 2 of the mirror pairs between the top two layers (module docstring
    # of sph_server.heat.heat_conduction) adds 0.36 % there; the plain sum misses 21 %
    assert np.allclose(mir[:2], bulk, rtol=5e-3)
    assert np.allclose(mir[2:], bulk, rtol=1e-12)
    Tl = top - x[:, 2]                        # linear in depth
    flux = rate(Tl, (pn, pd))
    assert np.all(np.abs(flux[layer[1] | layer[2] | layer[3]]) < 1e-12)
    interior = np.all((x > 3.0) & (x < 9.0), axis=1)
    Tr = np.random.default_rng(1).uniform(300, 400, x.shape[0])
    assert np.array_equal(rate(Tr, (pn, pd))[interior], rate(Tr, None)[interior])


def test_corrected_sum_conserves_energy_on_a_disordered_body():
    """Mirror terms and normalisation on a shaken lattice with a free surface and
    conductivity jumps: sum_i m_i dh_i/dt = 0 to round-off, and the normalisation is
    dim / (second kernel moment), 1/0.979 in a lattice bulk."""
    from sph_server.heat.heat_conduction import laplacian_normalisation

    x, m, rho, bc, start, idx, h = _half_space_lattice(10)
    rng = np.random.default_rng(2)
    x = x + rng.uniform(-0.15, 0.15, x.shape)
    start, idx = build_cell_list(x, 2 * h * 1.1)
    m = rng.uniform(0.8, 1.2, x.shape[0])
    rho = np.ones(x.shape[0])
    sig = kernel_sigma(h, 3, WENDLAND_C2)
    pn, pd = _planes(x, m, rho, bc, start, idx, h)
    c = np.empty(x.shape[0])
    laplacian_normalisation(x, m, rho, bc, pn, pd, start, idx, h, WENDLAND_C2, sig, c)
    T = rng.uniform(300, 400, x.shape[0])
    k = rng.uniform(20, 80, x.shape[0])
    out = np.empty(x.shape[0])
    heat_rates(x, m, rho, T, k, bc, pn, pd, c, start, idx, h, WENDLAND_C2, sig, out)
    assert np.count_nonzero(pd > 0) > 300
    assert abs(np.sum(m * out)) < 1e-12 * np.sum(np.abs(m * out))
    xl, ml, rl, bl, sl, il, hl = _half_space_lattice(10)
    cl = np.empty(xl.shape[0])
    pnl, pdl = _planes(xl, ml, rl, bl, sl, il, hl)
    laplacian_normalisation(xl, ml, rl, bl, pnl, pdl, sl, il, hl, WENDLAND_C2, sig, cl)
    inner = np.all((xl > 3) & (xl < 7), axis=1)
    assert np.allclose(cl[inner], 1.0 / 0.978895840890428, rtol=1e-12)


def test_wall_temperature_is_the_linear_extension_of_the_free_field():
    """A held wall behind free particles with T linear across the face: each wall particle
    shows the linear field at its own position (the Dirichlet surface on the face), not T_w."""
    from sph_server.fluid.boundary import wall_temperatures

    dx, h = 1.0, 1.3
    ax = np.arange(-3, 8) + 0.5
    g = np.meshgrid(ax, np.arange(10) + 0.5, indexing="ij")
    x = np.stack([a.ravel() for a in g], axis=1)
    bc = np.where(x[:, 0] < 0, 1, 0).astype(np.int8)
    T_w, grad = 500.0, -7.0
    T = np.where(bc == 1, T_w, T_w + grad * x[:, 0])
    start, idx = build_cell_list(x, 2 * h * 1.1)
    out = np.empty(x.shape[0])
    m = np.ones(x.shape[0])
    wall_temperatures(x, m, m, T, bc, start, idx, h, WENDLAND_C2, kernel_sigma(h, 2, WENDLAND_C2),
                      out)
    mid = (x[:, 1] > 3) & (x[:, 1] < 7)
    reach = bc.astype(bool) & (x[:, 0] > -2.0) & mid     # free particles within 2h
    assert np.allclose(out[reach], T_w + grad * x[reach, 0], rtol=0, atol=1e-9)
    assert np.all(out[bc == 0] == T[bc == 0])
    assert np.all(out[(bc == 1) & (x[:, 0] < -2.0)] == T_w)     # no free neighbour


def test_conduction_key_is_checked_and_each_method_runs():
    """``[solver] conduction``: a typo is an error naming the key; the three sums run and
    differ only where the support is truncated (here: every particle of a 6 x 6 block)."""
    from sph_server.base.scene import SceneError

    doc = {"name": "k", "dim": 2, "end_time": 1e-6, "material": MATERIAL,
           "physics": {"fluid": False, "heat_conduction": True, "gravity": False},
           "solver": {"dx": 1e-5, "conduction": "corected"},
           "box": [{"kind": "solid", "lower": [0.0, 0.0], "upper": [6e-5, 6e-5],
                    "temperature": 300.0}]}
    with pytest.raises(SceneError, match="conduction"):
        scene_from_dict(doc)
    rates = {}
    for method in ("corrected", "mirror", "cleary_monaghan"):
        doc["solver"]["conduction"] = method
        sim = Simulation.from_scene(scene_from_dict(doc))
        p = sim.particles
        p.h[:] = [enthalpy_from_temperature(T, sim.params_table[0])
                  for T in 300.0 + 1e6 * p.x[:, 0] ** 1]
        sim.refresh()
        sim.step()
        rates[method] = sim.dh.copy()
        assert abs(np.sum(p.m * sim.dh)) < 1e-12 * np.sum(np.abs(p.m * sim.dh))
    assert not np.array_equal(rates["corrected"], rates["mirror"])
    assert not np.array_equal(rates["mirror"], rates["cleary_monaghan"])
