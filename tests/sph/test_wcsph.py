"""WCSPH against references: hydrostatic tank (rho g h), 2D dam break (Martin & Moyce
1952), and the step-rejection / SolverError path."""

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from sph_server.solver.integrator import SolverError
from sph_server.base.scene import scene_from_dict
from sph_server.solver.simulation import Simulation

ROOT = Path(__file__).resolve().parents[2]
G = 9.81


def _tank(dx, H=0.4, W=0.4, c0=20.0):
    return scene_from_dict({
        "name": "tank", "dim": 2, "end_time": 10.0,
        "physics": {"delta_sph": True},
        "fluid": {"rho0": 1000.0, "c0": c0, "alpha": 0.1},
        "solver": {"dx": dx},
        "box": [{"kind": "fluid", "lower": [0, 0], "upper": [W, H], "hydrostatic": True},
                {"kind": "wall", "lower": [-3 * dx, -3 * dx], "upper": [W + 3 * dx, H + 0.1],
                 "cut_lower": [0, 0], "cut_upper": [W, H + 1.0]}],
    })


@pytest.mark.validation
def test_hydrostatic_tank():
    """Pressure vs the weight of the fluid above (rho g h, with the actual column mass),
    and spurious velocities small against sqrt(g H) after 1.5 s (25 sound crossings)."""
    dx, H, W = 0.02, 0.4, 0.4
    sim = Simulation.from_scene(_tank(dx, H, W))
    p_bottom, errs, vmaxes = [], [], []
    for t in np.linspace(1.0, 1.5, 6):
        sim.advance_to(t)
        part = sim.particles
        mob = sim.mobile.view(bool)
        z, pr, m = part.x[mob, 1], part.p[mob], part.m[mob]
        # reference: weight of the fluid above each particle per unit width (+ half its own)
        rows = np.round(z / dx).astype(int)
        ref = G * (np.array([m[rows > r].sum() for r in rows]) + 0.5 * np.array(
            [m[rows == r].sum() for r in rows])) / W
        low = rows == rows.min()
        p_bottom.append((pr[low].mean(), ref[low].mean()))
        errs.append(np.sqrt(np.mean((pr - ref) ** 2)) / (1000 * G * H))
        vmaxes.append(np.max(np.linalg.norm(part.v[mob], axis=1)))
    pb = np.mean([a for a, _ in p_bottom])
    pb_ref = np.mean([b for _, b in p_bottom])
    print(f"hydrostatic: bottom p {pb:.1f} Pa vs {pb_ref:.1f} Pa "
          f"({(pb - pb_ref) / pb_ref:+.2%}), rms profile error {max(errs):.2%}, "
          f"vmax/sqrt(gH) {max(vmaxes) / math.sqrt(G * H):.3f}")
    assert abs(pb - pb_ref) / pb_ref < 0.03
    assert max(errs) < 0.03
    assert max(vmaxes) < 0.05 * math.sqrt(G * H)
    # no wall penetration
    assert np.all(sim.particles.x[sim.mobile.view(bool)] > -0.5 * dx)


# Martin & Moyce (1952), n^2 = 2, a = 2.25 in: (t sqrt(2g/L), front / L), from
# pysph/examples/db_exp_data.py (reference/physics_data.md sect. 4e)
MARTIN_MOYCE = [(0.832, 1.217), (1.219, 1.474), (1.997, 2.292), (2.547, 2.995),
                (3.345, 4.134)]


def _dam_break(dx):
    doc = tomllib.loads((ROOT / "scenes" / "dam_break_2d.toml").read_text())
    doc["solver"]["dx"] = dx
    doc["box"][1]["lower"] = [-3 * dx, -3 * dx]
    doc["box"][1]["upper"] = [0.4 + 3 * dx, 0.3]
    return Simulation.from_scene(scene_from_dict(doc))


def _front_errors(dx, T_max):
    L = 0.1
    sim = _dam_break(dx)
    rel, fronts = [], []
    for T, Z in MARTIN_MOYCE:
        if T > T_max:
            break
        sim.advance_to(T / math.sqrt(2 * G / L))
        front = sim.particles.x[sim.mobile.view(bool), 0].max() / L
        fronts.append((T, front))
        rel.append((front - Z) / Z)
    return rel, fronts


def _check_front(rel, fronts):
    print("dam break front (T, Z_sph), relative to Martin & Moyce:", fronts, rel)
    # SPH runs ahead of the experiment (gate opening delays the real surge); the
    # literature reports ~10 %: allow 20 %, and require the right speed.
    assert max(abs(r) for r in rel) < 0.20
    (T1, Z1), (T2, Z2) = fronts[-2], fronts[-1]
    exp = dict(MARTIN_MOYCE)
    speed, speed_exp = (Z2 - Z1) / (T2 - T1), (exp[T2] - exp[T1]) / (T2 - T1)
    assert abs(speed - speed_exp) / speed_exp < 0.2


@pytest.mark.validation
def test_dam_break_front_short():
    """L/20 resolution up to t sqrt(2g/L) = 2.55 (before the far wall)."""
    _check_front(*_front_errors(0.005, 2.6))


@pytest.mark.slow
@pytest.mark.validation
def test_dam_break_front_fine():
    _check_front(*_front_errors(0.0025, 2.6))


class _NanUntil:
    """A force term that poisons the acceleration while dt is above a threshold."""

    name = "poison"

    def __init__(self, dt_ok, always=False):
        self.dt_ok, self.always = dt_ok, always

    def add_rates(self, sim, a, dh):
        if self.always or sim._trial_dt > self.dt_ok:
            a[np.flatnonzero(sim.mobile)[0], 0] = np.nan


def test_nonfinite_step_is_rejected_then_error_names_field_and_limit():
    sim = _dam_break(0.01)
    limits = sim.time_step_limits()
    dt_full = min(limits.values())
    sim.register_term(_NanUntil(dt_full / 3))
    sim.step()
    assert sim.stats.rejected_steps == 2  # dt, dt/2 rejected; dt/4 accepted
    assert sim.dt == pytest.approx(dt_full / 4, rel=0.05)
    assert np.all(np.isfinite(sim.particles.v))
    sim2 = _dam_break(0.01)
    sim2.register_term(_NanUntil(0.0, always=True))
    with pytest.raises(SolverError, match=r"field '[xv]'.*governing limit: 'acoustic'"):
        sim2.step()
