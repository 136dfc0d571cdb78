"""Stefan melting through the whole SPH solver: front position against the Neumann solution.

A semi-infinite iron solid at its melting point T_m is melted by a wall held at
T_w = T_m + ΔT (``scenes/stefan_1d.toml``: a quasi-1D 2D strip, heat conduction and phase
change on, fluid off, so the particles stay put and only the enthalpy evolves). The scene runs
through the coupled runner (``sph_server.run.runner.CoupledRun``, no laser), which applies
``sph_server.heat.phase_change.PhaseChangeStep`` after every SPH step, as a real run does.

Exact one-phase solution (Neumann; Carslaw & Jaeger 1959, sect. 11.2, with the solid at T_m):

    X(t) = 2 λ √(α t),   λ e^{λ²} erf λ = St/√π,   St = c_l ΔT / H_f,
    T(x, t) = T_w − ΔT erf(x / (2√(α t))) / erf λ   for 0 < x < X(t).

λ comes from ``tests.physics.test_phase_change.neumann_lambda`` (the two-phase root, here with
St_s = 0). The numerical front on a row of particles is where the specific enthalpy crosses the
middle of the melting range, h_sol + H_f/2, interpolated linearly between the two particles
that bracket it; it is averaged over the strip's middle rows (the free top and bottom edges
conduct less, missing half their kernel, so the middle is the 1D answer).
"""

from __future__ import annotations

import math
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from scipy.special import erf

from sph_server.heat import enthalpy as en
from sph_server.base import particles as P
from sph_server.run.runner import CoupledRun
from sph_server.base.scene import scene_from_dict
from tests.physics.test_phase_change import neumann_lambda

ROOT = Path(__file__).resolve().parents[2]
SCENE = ROOT / "scenes" / "stefan_1d.toml"


def front_position(x, h, h_mid):
    """Front on one row: where h (decreasing away from the wall) first falls below h_mid.

    x : (n,) float64, m — positions along the row, any order; h : (n,) float64, J/kg.
    Returns the linearly interpolated crossing (m); the first particle's x if it is already
    below h_mid, and nan if no particle is (the front has left the row).
    """
    x = np.asarray(x, dtype=np.float64)
    h = np.asarray(h, dtype=np.float64)
    if x.shape != h.shape or x.ndim != 1 or x.size == 0:
        raise ValueError(f"x and h must be equal 1D arrays, got {x.shape} and {h.shape}")
    o = np.argsort(x)
    x, h = x[o], h[o]
    below = np.flatnonzero(h < h_mid)
    if below.size == 0:
        return math.nan
    i = below[0]
    if i == 0:
        return float(x[0])
    return float(x[i - 1] + (h[i - 1] - h_mid) / (h[i - 1] - h[i]) * (x[i] - x[i - 1]))


@dataclass
class StefanResult:
    """Front history of one run: ``t``, ``X``, ``X_exact`` (k,) float64 in s and m."""

    dx: float
    t: np.ndarray
    X: np.ndarray
    X_exact: np.ndarray
    lam: float
    T_liquid_error: float   # max |T − T_exact| / ΔT over the middle rows' liquid at the end
    wall_s: float
    steps: int
    particles: int

    def mean_error(self, t_min_frac=0.2) -> float:
        """Mean of |X − X_exact| / X_exact over the samples with t ≥ t_min_frac · t_end."""
        sel = self.t >= t_min_frac * self.t[-1] * (1 - 1e-9)
        return float(np.mean(np.abs(self.X[sel] - self.X_exact[sel]) / self.X_exact[sel]))


def stefan_doc(dx, end_time=None, path=SCENE, conduction=None):
    """``scenes/stefan_1d.toml`` as a dict at spacing dx (the wall kept 3 dx thick);
    ``conduction`` overrides ``[solver] conduction``."""
    doc = tomllib.loads(Path(path).read_text())
    doc["solver"]["dx"] = float(dx)
    if conduction is not None:
        doc["solver"]["conduction"] = conduction
    if end_time is not None:
        doc["end_time"] = float(end_time)
    wall = [b for b in doc["box"] if b["kind"] == "wall"]
    if len(wall) != 1:
        raise ValueError(f"{path}: expected one wall box, found {len(wall)}")
    wall[0]["lower"][0] = wall[0]["upper"][0] - 3.0 * dx
    return doc


def stefan_front(dx, end_time=None, path=SCENE, conduction=None) -> StefanResult:
    """Run the Stefan scene at spacing dx and record the front at every exchange interval
    (0.1 ms by default) against the Neumann solution."""
    doc = stefan_doc(dx, end_time, path, conduction)
    scene = scene_from_dict(doc, str(path))
    walls = [b for b in scene.boxes if b.kind == "wall"]
    solids = [b for b in scene.boxes if b.kind == "solid"]
    T_w, T_s0 = walls[0].temperature, solids[0].temperature
    x_wall = walls[0].upper[0]
    y_mid = 0.5 * (solids[0].lower[1] + solids[0].upper[1])
    with tempfile.TemporaryDirectory() as out:
        run = CoupledRun(scene, out)
        sim = run.sim
        mat = sim.materials[0]
        prm = sim.params_table[0]
        if not (mat.T_solidus == mat.T_liquidus == T_s0):
            raise ValueError("the one-phase Neumann check needs a pure metal with the solid at T_m")
        h_mid = prm[en.H_SOL] + 0.5 * prm[en.H_F]
        alpha = mat.k_l / (mat.rho_l * mat.c_l)
        dT = T_w - mat.T_liquidus
        lam = neumann_lambda(mat.c_l * dT / mat.H_f, 0.0, 1.0)
        times, fronts = [], []

        def rows():
            p = sim.particles
            mid = (np.abs(p.x[:, 1] - y_mid) < 0.75 * dx) & (p.kind != P.KIND_WALL)
            for yv in np.unique(p.x[mid, 1]):
                yield mid & (p.x[:, 1] == yv)

        def record(**_):
            p = sim.particles
            times.append(sim.t)
            fronts.append(np.mean([front_position(p.x[r, 0], p.h[r], h_mid) for r in rows()]) - x_wall)

        t0 = time.perf_counter()
        summary = run.run(None, record)
        wall_s = time.perf_counter() - t0
        p = sim.particles
        t = np.array(times)
        X_exact = 2.0 * lam * np.sqrt(alpha * t)
        err_T = 0.0
        for r in rows():
            xi = p.x[r, 0] - x_wall
            liq = xi < 0.9 * X_exact[-1]
            T_ex = T_w - dT * erf(xi[liq] / (2 * math.sqrt(alpha * t[-1]))) / erf(lam)
            err_T = max(err_T, float(np.max(np.abs(p.T[r][liq] - T_ex))) / dT)
    return StefanResult(dx, t, np.array(fronts), X_exact, lam, err_T, wall_s, summary["steps"],
                        summary["particles_initial"])


def _report(res: StefanResult):
    print(f"Stefan SPH dx = {res.dx * 1e6:.1f} um: {res.particles} particles, {res.steps} steps, "
          f"{res.wall_s:.1f} s; X({res.t[-1] * 1e3:.2f} ms) = {res.X[-1] * 1e6:.1f} um "
          f"(exact {res.X_exact[-1] * 1e6:.1f}); mean front error {res.mean_error():.2%}; "
          f"liquid T error {res.T_liquid_error:.2%} of dT")


@pytest.mark.validation
def test_front_position_helper():
    x = np.array([3.0, 1.0, 2.0, 4.0])
    h = np.array([2.0, 6.0, 4.0, 1.0])
    assert front_position(x, h, 3.0) == pytest.approx(2.5)
    assert math.isnan(front_position(x, h, 0.5))
    with pytest.raises(ValueError, match="equal 1D"):
        front_position(x, h[:2], 3.0)


@pytest.mark.validation
def test_stefan_front_against_neumann_at_two_resolutions():
    """dx = 20 and 10 µm: the mean front error (t ≥ 0.5 ms) falls with resolution.

    With the plain sum (``conduction = "cleary_monaghan"``) the front lagged by about
    0.8 dx: the fixed-temperature wall was its particles' temperature, which put the
    Dirichlet surface inside the wall: 8.0 % and 4.9 % (order 0.7), liquid T within 3.6 % of
    ΔT.  The corrected sum (default) extrapolates the free field through the wall value:
    measured 0.72 % and 0.37 %, liquid T within 0.46 % and 0.28 % of ΔT."""
    coarse, fine = stefan_front(2e-5), stefan_front(1e-5)
    for r in (coarse, fine):
        _report(r)
    e1, e2 = coarse.mean_error(), fine.mean_error()
    assert fine.X_exact[-1] > 200e-6 and np.all(np.isfinite(fine.X))
    assert np.all(np.diff(fine.X) > 0)          # the front only advances
    assert e1 < 0.12 and e2 < 0.07
    assert e2 < 0.75 * e1
    assert fine.T_liquid_error < 0.05
    assert e1 < 0.012 and e2 < 0.006 and fine.T_liquid_error < 0.005   # corrected sum


@pytest.mark.slow
@pytest.mark.validation
def test_stefan_front_converges_at_5um():
    """dx = 5 µm continues the trend (3.2 % measured with the plain sum, 0.20 % with the
    corrected one; 7 s alone, up to 150 s on busy shared cores)."""
    fine, finer = stefan_front(1e-5), stefan_front(5e-6)
    for r in (fine, finer):
        _report(r)
    assert finer.mean_error() < 0.045
    assert finer.mean_error() < 0.8 * fine.mean_error()
