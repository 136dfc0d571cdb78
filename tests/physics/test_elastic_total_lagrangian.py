"""The total-Lagrangian substep of the elastic solid (``[solver] solid_formulation =
"total_lagrangian"``, ``sph_server.solid.total_lagrangian``).

Checked here:

* the kernels: F is exact (F = A) at every row of a block under an affine map, its surface
  included, and the hourglass force then vanishes; the pair forces are antisymmetric, so the
  solid's momentum sums to round-off for a random deformation;
* the validation cases of ``test_elastic_in_simulation`` / ``test_elastic_substeps`` /
  ``test_elastic_support`` with the TL substep at their tolerances (from the analytic
  answers): free thermal expansion, the bar's period, the column under its weight on the
  clamp and on the contact support, a heated block sliding along a contact support;
* the melt-pool plate (melting: particles leave the reference) conserves momentum to
  round-off; a resume from the checkpoint is bit for bit; the scene keys are validated.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sph_server.base import particles as P
from sph_server.base.kernels import kernel_code, kernel_sigma
from sph_server.base.neighbours import build_cell_list
from sph_server.base.scene import SceneError
from sph_server.heat.phase_change import PhaseChangeStep
from sph_server.solid.elastic_solid import elastic_moduli
from sph_server.solid.total_lagrangian import tl_momentum, tl_reference, tl_stress
from sph_server.solver.simulation import Simulation

from tests.physics.test_elastic_in_simulation import (DX, IRON, column_under_gravity, one_thread,  # noqa: F401
                                                      scene, solid_box)
from tests.physics.test_elastic_substeps import melt_pool_plate

TL = {"solid_substeps": 8, "solid_formulation": "total_lagrangian"}


def lattice_block(n, dim):
    """An n^dim lattice of spacing DX (cell centres)."""
    axes = [np.arange(n) * DX + 0.5 * DX] * dim
    return np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)


def kernels_on(x, y, dim, hourglass=0.1, T_rise=0.0):
    """Reference at x, then F, Q and the accelerations at the deformed positions y (free
    solid, no walls); returns (F, acc, m)."""
    n = x.shape[0]
    h = 1.3 * DX
    kernel = kernel_code("wendland_c2")
    w_norm = kernel_sigma(h, dim, kernel)
    start, idx = build_cell_list(x, 2 * h * 1.1, None, None)
    solid = np.ones(n, dtype=np.int8)
    wall = np.zeros(n, dtype=np.int8)
    rho = np.full(n, IRON.rho_s)
    m = rho * DX ** dim
    K, mu = elastic_moduli(IRON.E, IRON.nu, dim)
    ref = tl_reference(solid, wall, x, m, rho, start, idx, h, w_norm, kernel, True, IRON.E,
                       hourglass)
    rs, ri, rX, g_own, g_mir, hg, ws, wi, iso = ref
    F_prev = np.tile(np.eye(dim), (n, 1, 1))
    F = np.empty((n, dim, dim))
    Fr = np.empty((n, dim, dim))
    Q = np.empty((n, dim, dim))
    p = np.empty(n)
    S = np.empty((n, dim, dim))
    rho_out = np.empty(n)
    T = np.full(n, 300.0 + T_rise)
    tl_stress(solid, iso, y, np.zeros_like(y), T, m, rho, np.full(n, 300.0), F_prev, rs, ri,
              g_own, K, mu, IRON.alpha_lin, 0.0, F, Fr, Q, p, S, rho_out)
    acc = np.zeros((n, dim))
    tl_momentum(solid, iso, y, m, Fr, Q, rs, ri, rX, g_own, g_mir, hg, ws, wi, h, w_norm, kernel,
                0.0, 0.0, rho, 1.0, acc)
    return F, acc, m, p, S, rho_out


@pytest.mark.parametrize("dim", [2, 3])
def test_deformation_gradient_is_exact_for_an_affine_map(dim):
    """y = A x + b: F = A at every particle (corners and faces included: the corrected
    reference gradient is exact for linear fields), to 1e-12; with hourglass control the
    force of a uniform stretch vanishes at round-off in the interior (rows whose neighbours'
    neighbourhoods are all full: 2 x 2.6 dx from every face; nearer the surface the
    neighbours' corrections differ and the sum of g_ij - g_ji is not zero) and the hourglass
    force is zero everywhere."""
    n = 12
    x = lattice_block(n, dim)
    rng = np.random.default_rng(1)
    A = np.eye(dim) + 1e-3 * rng.standard_normal((dim, dim))
    y = x @ A.T + 1e-4
    F, acc, _, _, _, _ = kernels_on(x, y, dim)
    assert np.allclose(F, A, rtol=0, atol=1e-12), np.abs(F - A).max()
    inner = np.all((x > 5.2 * DX) & (x < (n - 5.2) * DX), axis=1)
    assert inner.sum() == 2 ** dim
    F0, acc0, _, _, _, _ = kernels_on(x, y, dim, hourglass=0.0)
    scale = np.abs(acc0).max()
    assert np.abs(acc[inner]).max() < 1e-9 * scale
    assert np.allclose(acc, acc0, rtol=0, atol=1e-9 * scale)  # hourglass: zero for affine


@pytest.mark.parametrize("dim", [2, 3])
def test_free_thermal_expansion_is_stress_free(dim):
    """y = (1 + alpha dT) x at T_free + dT: no stress (p, S at round-off of K alpha dT),
    rho = rho_free / (1 + alpha dT)^dim."""
    n = 6
    x = lattice_block(n, dim)
    dT = 500.0
    beta = 1.0 + IRON.alpha_lin * dT
    F, acc, _, p, S, rho = kernels_on(x, beta * x, dim, T_rise=dT)
    K, _ = elastic_moduli(IRON.E, IRON.nu, dim)
    assert np.abs(p).max() < 1e-9 * K * IRON.alpha_lin * dT
    assert np.abs(S).max() < 1e-9 * K * IRON.alpha_lin * dT
    assert np.allclose(rho, IRON.rho_s / beta ** dim, rtol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_pair_forces_conserve_momentum(dim):
    """A random (non-affine) deformation of a block: sum_i m_i a_i at round-off of
    sum_i m_i |a_i| (1e-13), with and without hourglass control; the hourglass force is
    non-zero for it (it resists the non-affine part)."""
    n = 6
    x = lattice_block(n, dim)
    rng = np.random.default_rng(2)
    y = x + 2e-3 * DX * rng.standard_normal(x.shape)
    for gamma in (0.0, 0.1):
        _, acc, m, _, _, _ = kernels_on(x, y, dim, hourglass=gamma)
        f = m[:, None] * acc
        assert np.abs(f.sum(axis=0)).max() < 1e-13 * np.abs(f).sum(), gamma
    _, a0, _, _, _, _ = kernels_on(x, y, dim, hourglass=0.0)
    _, a1, _, _, _, _ = kernels_on(x, y, dim, hourglass=0.1)
    assert np.abs(a1 - a0).max() > 1e-3 * np.abs(a0).max()


@pytest.mark.validation
def test_free_expansion_tl():
    """The 10x10 block of ``test_free_thermal_expansion_is_alpha_dT`` with 8 TL substeps:
    strain within 5 % of alpha dT (measured 1.00008), p and S below 2 % of K alpha dT."""
    n, dT = 10, 500.0
    sim = Simulation.from_scene(scene([solid_box(n, n)], {"solid_viscosity": 1.0}, solver=TL))
    assert sim.tl
    p = sim.particles
    x0 = p.x.copy()
    transit = n * DX / sim.c_solid
    ramp = 5 * transit
    sim.set_heat_source(np.full(p.n, IRON.c_s * dT / ramp))
    sim.advance_to(ramp)
    sim.set_heat_source(np.zeros(p.n))
    sim.advance_to(ramp + 25 * transit)
    assert np.allclose(p.T, 300.0 + dT, rtol=1e-9)
    scale = sim.K * IRON.alpha_lin * dT
    for ax in (0, 1):
        strain = np.ptp(p.x[:, ax]) / np.ptp(x0[:, ax]) - 1.0
        assert abs(strain / (IRON.alpha_lin * dT) - 1.0) < 0.05, (ax, strain)
    assert np.max(np.abs(p.p)) < 0.02 * scale
    assert np.max(np.abs(sim.S)) < 0.02 * scale
    assert sim.stats.substeps_max == 8


@pytest.mark.validation
def test_bar_period_tl():
    """The free-free bar of ``test_bar_period_with_substeps`` with 8 TL substeps: the
    period within 10 % of 2 L / sqrt(E / rho_s) (measured 1.0027; the rate form 1.0450)."""
    nx, ny = 40, 8
    sim = Simulation.from_scene(scene([solid_box(nx, ny)],
                                      {"solid_viscosity": 0.1, "solid_artificial_stress": 0.0},
                                      solver=TL))
    p = sim.particles
    length = nx * DX
    c_bar = math.sqrt(IRON.E / IRON.rho_s)
    p.v[:, 0] = 1e-3 * c_bar * np.cos(math.pi * p.x[:, 0] / length)
    sim.refresh()
    period = 2 * length / c_bar
    left = np.zeros(p.n, dtype=bool)
    left[np.flatnonzero(p.x[:, 0] < length / 2)] = True
    sim.add_permute_listener(lambda order: left.__setitem__(slice(None), left[order]))
    ts, us = [], []
    while sim.t < period:
        sim.step()
        ts.append(sim.t)
        us.append(p.v[left, 0].mean())
    ts, us = np.array(ts), np.array(us)
    k = np.flatnonzero(us[:-1] * us[1:] < 0)
    zc = ts[k] - us[k] * (ts[k + 1] - ts[k]) / (us[k + 1] - us[k])
    assert zc.shape[0] == 2, zc
    measured = 2 * (zc[1] - zc[0])
    assert abs(measured / period - 1.0) < 0.10, measured / period


@pytest.mark.validation
def test_column_tl():
    """The column of ``test_column_with_substeps`` (the clamp) with 8 TL substeps:
    mid-column pressure within 12 % and top shortening within 20 % of the plane-stress
    statics (measured 1.015 and 1.071; the rate form 1.082 and 1.129)."""
    sim, ratio_p, ratio_d = column_under_gravity(solver=TL)
    assert sim.tl and sim.stats.substeps_max == 8
    assert abs(ratio_p - 1.0) < 0.12, ratio_p
    assert abs(ratio_d - 1.0) < 0.20, ratio_d
    assert sim.particles.x[sim.solid.view(bool), 1].min() > 0.0


@pytest.mark.validation
def test_column_on_contact_support_tl():
    """The column of ``test_column_stands_on_a_contact_support`` with 8 TL substeps, over 24
    periods: mid-column pressure within 12 %, the column's own shortening (top minus bottom
    row) within 20 % of the statics, and it stands on the wall."""
    rec = {}
    sim, ratio_p, ratio_d = column_under_gravity(solver=TL, support="contact", record=rec,
                                                 periods=24)
    H, g, rho, E = 16 * DX, rec["g"], IRON.rho_s, IRON.E
    top = (H - 0.5 * DX) - ratio_d * rho * g * H ** 2 / (2 * E)
    own = (H - DX) - (top - rec["bottom_z"])
    ratio_own = own / (rho * g * H * (H - DX) / (2 * E))
    assert abs(ratio_p - 1.0) < 0.12, ratio_p
    assert abs(ratio_own - 1.0) < 0.20, ratio_own
    assert sim.particles.x[sim.solid.view(bool), 1].min() > -0.5 * DX


@pytest.mark.validation
def test_heated_block_slides_on_contact_support_tl():
    """``test_heated_block_expands_freely_along_a_contact_support`` with 8 TL substeps:
    strain along the support within 3 % of alpha dT in the bottom, middle and top rows,
    vertical strain within 3 %, p and S below 2 % of K alpha dT, on the wall."""
    n, dT = 10, 500.0
    boxes = [solid_box(n, n),
             {"kind": "wall", "lower": [-3 * DX, -3 * DX], "upper": [(n + 3) * DX, 0.0]}]
    sim = Simulation.from_scene(scene(boxes, {"solid_viscosity": 1.0, "solid_support": "contact"},
                                      solver=TL))
    p = sim.particles
    solid0 = sim.solid.view(bool).copy()
    ramp = 5 * n * DX / sim.c_solid
    sim.set_heat_source(np.where(solid0, IRON.c_s * dT / ramp, 0.0))
    sim.advance_to(ramp)
    sim.set_heat_source(np.zeros(p.n))
    sim.advance_to(6 * ramp)
    s = sim.solid.view(bool)
    z = p.x[:, 1]
    row = np.round((z - z[s].min()) / DX).astype(int)
    aT = IRON.alpha_lin * dT
    for k in (0, 1, n // 2, n - 1):
        r = np.flatnonzero(s & (row == k))
        strain = np.ptp(p.x[r, 0]) / ((n - 1) * DX) - 1.0
        assert abs(strain / aT - 1.0) < 0.03, (k, strain / aT)
    strain_z = np.ptp(p.x[s, 1]) / ((n - 1) * DX) - 1.0
    assert abs(strain_z / aT - 1.0) < 0.03, strain_z / aT
    assert np.max(np.abs(p.p[s])) < 0.02 * sim.K * aT
    assert np.max(np.abs(sim.S[s])) < 0.02 * sim.K * aT
    assert p.x[s, 1].min() > 0.0


def test_melt_pool_plate_conserves_momentum_tl():
    """The melt-pool plate of ``test_melt_pool_on_elastic_plate_conserves_momentum_and_energy``
    with the TL substep: the spot melts (its particles leave the reference, which is rebuilt
    without them), total momentum stays at round-off (< 1e-10 of sum m |v|), thermal stress
    builds around the spot, every field finite."""
    sim, _ = melt_pool_plate(solver_keys={"solid_formulation": "total_lagrangian"})
    assert sim.tl
    p = sim.particles
    phase_step = PhaseChangeStep(sim)
    worst = 0.0
    for _ in range(150):
        sim.step()
        phase_step(sim)
        mom = np.abs((p.m[:, None] * p.v).sum(axis=0)).max()
        scale = np.sum(p.m * np.linalg.norm(p.v, axis=1))
        worst = max(worst, mom / scale)
    assert (p.phase == P.PHASE_LIQUID).sum() >= 8
    solid = sim.solid.view(bool)
    assert np.max(np.abs(sim.S[solid])) > 1e6
    assert worst < 1e-10, worst
    for arr in (p.x, p.v, p.rho, sim.S):
        assert np.all(np.isfinite(arr))


def test_resume_tl_is_bit_for_bit():
    """The melt-pool plate with the TL substep stopped after 30 steps and resumed from
    ``state()`` (the reference's positions, densities and F are in it) follows the
    uninterrupted run to the last bit for 30 more."""
    sim, _ = melt_pool_plate(solver_keys={"solid_formulation": "total_lagrangian"})
    for _ in range(30):
        sim.step()
    state = {k: np.copy(v) for k, v in sim.state().items()}
    stats = sim.stats.as_dict()
    for _ in range(30):
        sim.step()
    resumed = Simulation.from_state(sim.scene, state, stats)
    for _ in range(30):
        resumed.step()
    a, b = sim.state(), resumed.state()
    assert "tl_F" in a and a.keys() == b.keys()
    for key in a:
        assert np.array_equal(a[key], b[key]), key


def test_formulation_keys_are_validated():
    for solver, msg in (({"solid_substeps": 8, "solid_formulation": "tl"},
                         "solid_formulation' must be 'updated' or 'total_lagrangian'"),
                        ({"solid_formulation": "total_lagrangian"},
                         "needs solid_substeps > 1"),
                        ({"solid_substeps": 8, "solid_hourglass": -1.0},
                         "solid_hourglass' must be >= 0")):
        with pytest.raises(SceneError, match=msg):
            scene([solid_box(3, 3)], solver=solver)
    sc = scene([solid_box(3, 3)], solver={"solid_substeps": 8})
    assert sc.solver.solid_formulation == "updated" and sc.solver.solid_hourglass == 0.1
    assert not Simulation.from_scene(sc).tl


@pytest.mark.parametrize("clamp", [True, False])
def test_3d_scalar_kernels_match_the_generic_ones(clamp):
    """``tl_stress_3d`` / ``tl_momentum_3d`` (the sums in scalars) against ``tl_stress`` /
    ``tl_momentum`` on a 3D block on a wall (clamp: walls in the reference; contact: the
    contact loop), deformed non-affinely, moving, heated, with F_prev != I, viscosity and
    hourglass on: every output equal to 1e-12 of its scale."""
    from sph_server.solid.total_lagrangian import tl_momentum_3d, tl_stress_3d

    dim, n = 3, 6
    blk = lattice_block(n, dim)
    wall = lattice_block(n, dim)[: n * n * 2].copy()
    wall[:, 2] = -(wall[:, 2] - 0.5 * DX) - 0.5 * DX  # two layers below z = 0
    x = np.vstack([blk, wall])
    N = x.shape[0]
    solid = np.zeros(N, dtype=np.int8)
    solid[: blk.shape[0]] = 1
    fixed = (1 - solid).astype(np.int8)
    rng = np.random.default_rng(3)
    h = 1.3 * DX
    kernel = kernel_code("wendland_c2")
    w_norm = kernel_sigma(h, dim, kernel)
    start, idx = build_cell_list(x, 2 * h * 1.1, None, None)
    rho = np.full(N, IRON.rho_s)
    m = rho * DX ** dim
    K, mu = elastic_moduli(IRON.E, IRON.nu, dim)
    ref = tl_reference(solid, fixed, x, m, rho, start, idx, h, w_norm, kernel, clamp, IRON.E, 0.1)
    rs, ri, rX, g_own, g_mir, hg, ws, wi, iso = ref
    y = x.copy()
    y[solid == 1] += 3e-3 * DX * rng.standard_normal((blk.shape[0], dim))
    v = np.zeros_like(x)
    v[solid == 1] = rng.standard_normal((blk.shape[0], dim))
    F_prev = np.tile(np.eye(dim), (N, 1, 1)) + 1e-3 * rng.standard_normal((N, dim, dim))
    T = 300.0 + 100.0 * rng.random(N)
    outs = []
    for stress, mom in ((tl_stress, tl_momentum), (tl_stress_3d, tl_momentum_3d)):
        F, Fr, Q, S = (np.zeros((N, dim, dim)) for _ in range(4))
        p, rho_out = np.zeros(N), np.zeros(N)
        stress(solid, iso, y, v, T, m, rho, np.full(N, 300.0), F_prev, rs, ri, g_own, K, mu,
               IRON.alpha_lin, 0.5, F, Fr, Q, p, S, rho_out)
        acc = np.zeros((N, dim))
        mom(solid, iso, y, m, Fr, Q, rs, ri, rX, g_own, g_mir, hg, ws, wi, h, w_norm, kernel,
            0.5 * kernel_sigma(h, dim, kernel), K / IRON.rho_s, rho, 1.0, acc)
        outs.append((F, Fr, Q, S, p, rho_out, acc))
    for a, b in zip(*outs):
        assert np.allclose(a, b, rtol=0, atol=1e-12 * np.abs(a).max()), np.abs(a - b).max()
    assert np.abs(outs[0][-1]).max() > 0


def test_reference_with_isolated_rows_is_stress_free():
    """A 2D block with a particle off its corner that sees only the corner particle (its B
    has rank 1: isolated, no pairs) and a lone one: at the reference every row's F is I to
    1e-12 — the corner's B sums exactly the pairs it holds, the isolated neighbour left out of
    both (before, B kept it and the corner started strained)."""
    dim = 2
    blk = lattice_block(6, dim)
    extra = np.array([[7.3 * DX, 7.3 * DX], [-3.0 * DX, -3.0 * DX]])
    x = np.vstack([blk, extra])
    n = x.shape[0]
    h = 1.3 * DX
    kernel = kernel_code("wendland_c2")
    w_norm = kernel_sigma(h, dim, kernel)
    start, idx = build_cell_list(x, 2 * h * 1.1, None, None)
    solid = np.ones(n, dtype=np.int8)
    rho = np.full(n, IRON.rho_s)
    m = rho * DX ** dim
    rs, ri, rX, g_own, g_mir, hg, ws, wi, iso = tl_reference(
        solid, np.zeros(n, dtype=np.int8), x, m, rho, start, idx, h, w_norm, kernel, True,
        IRON.E, 0.1)
    assert iso[-1] == 1 and iso[-2] == 1 and iso[:-2].sum() == 0
    corner = np.argmax(blk[:, 0] + blk[:, 1])
    assert np.linalg.norm(x[corner] - x[-2]) < 2 * 1.3 * DX  # the corner sees it
    K, mu = elastic_moduli(IRON.E, IRON.nu, dim)
    F, Fr, Q, S = (np.zeros((n, dim, dim)) for _ in range(4))
    p, rho_out = np.zeros(n), np.zeros(n)
    tl_stress(solid, iso, x, np.zeros_like(x), np.full(n, 300.0), m, rho, np.full(n, 300.0),
              np.tile(np.eye(dim), (n, 1, 1)), rs, ri, g_own, K, mu, IRON.alpha_lin, 0.0,
              F, Fr, Q, p, S, rho_out)
    assert np.allclose(F, np.eye(dim), rtol=0, atol=1e-12), np.abs(F - np.eye(dim)).max()
    assert np.abs(p).max() < 1e-6 * K * 1e-6
