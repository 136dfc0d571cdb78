"""``[solver] reuse_rates``: the rates kept through a neighbour build and the heat sources'
part replaced after a re-deposit (``sph_server.solver.simulation.Simulation``,
``_rebuild_neighbours`` / ``_mirror_rates`` / ``_replace_heat_sources``), each against a
fresh evaluation of the same state, on a quarter plate (symmetry planes x = 0 and y = 0)
with a moving melt, heat sources, recoil, surface tension and Marangoni."""

import numpy as np
import pytest

from sph_server.base.scene import SceneError, scene_from_dict
from sph_server.heat.enthalpy import H_EV0
from sph_server.solver.arrays import _with_ghost_rows
from sph_server.solver import simulation
from sph_server.solver.simulation import Simulation

#: a pair sum of <= ~150 terms in another order moves by <= ~150 eps sum|terms|; with
#: sum|terms| up to ~50 max|rate| (pressure terms cancelling) that is ~1e-12 max|rate|.
#: Measured: 2e-17 ... 8e-17 (test_carried_rates_are_a_fresh_evaluation_after_a_build).
ROUND_OFF = 1e-12


def _scene(reuse=True, **physics):
    ph = {"fluid": True, "heat_conduction": True, "gravity": True, "phase_change": True,
          "recoil": True, "surface_tension": True, "marangoni": True}
    ph.update(physics)
    d = {"version": 1, "name": "reuse_rates", "dim": 3, "end_time": 1e-3, "material": "iron",
         "physics": ph, "fluid": {"c0": 50.0, "rho0": 7874.0},
         "solver": {"dx": 5e-5, "skin_factor": 0.25, "reuse_rates": reuse},
         # a cold plate with a molten block on it at both planes
         "box": [{"kind": "solid", "lower": [0.0, 0.0, -4e-4], "upper": [5e-4, 5e-4, -1e-4],
                  "temperature": 300.0},
                 {"kind": "solid", "lower": [0.0, 0.0, -1e-4], "upper": [1.5e-4, 1.5e-4, 1e-4],
                  "temperature": 2300.0}],
         "domain": {"symmetry": ["x", "y"]}}
    return scene_from_dict(d)


def _weld_like(reuse=True):
    """The melt moving at up to 2 m/s, heated (W/kg) with its top layer evaporating (h on
    the evaporation plateau, so the recoil acts), a few steps on."""
    sim = Simulation.from_scene(_scene(reuse))
    sim.advance()  # the block is liquid from the first phase change on
    p = sim.particles
    n = p.n
    melt = sim.mobile[:n].view(bool)
    rng = np.random.default_rng(1)
    p.v[melt] = rng.uniform(-2.0, 2.0, (int(melt.sum()), 3))
    top = melt & (p.x[:n, 2] > p.x[:n, 2][melt].max() - 1e-6)
    p.h[top] = sim.params_table[p.material[top], H_EV0] + 1e3
    q = np.zeros(n)
    q[melt] = rng.uniform(0.0, 2e10, int(melt.sum()))
    q[top] = 5e10
    sim.set_heat_source(q)
    sim.refresh()
    for _ in range(3):
        sim.advance()
    return sim, rng


_evaluate = _with_ghost_rows(lambda sim, *rates: sim._evaluate(*rates))


def _fresh(sim):
    """A fresh evaluation of the state now into new arrays (a, drho, dh, all rows)."""
    out = np.empty_like(sim.a), np.empty_like(sim.drho), np.empty_like(sim.dh)
    _evaluate(sim, *out, sim.dS)
    return out


def test_carried_rates_are_a_fresh_evaluation_after_a_build(monkeypatch):
    sim, rng = _weld_like()
    p = sim.particles
    n = sim.n_real
    melt = sim.mobile[:n].view(bool)
    # a melt particle 10 um from the plane x = 0 at a build in a shuffled row order (the
    # next build's cell order then moves every row) ...
    i = int(np.flatnonzero(melt & (p.x[:n, 0] < 3e-5))[0])
    p.x[i, 0] = 1e-5
    sim.refresh()
    monkeypatch.setattr(simulation, "cell_order", lambda x, radius: rng.permutation(x.shape[0]))
    sim.refresh_neighbours()
    monkeypatch.undo()
    i = int(np.flatnonzero(p.x[:n, 0] == 1e-5)[0])
    # ... the melt moves (< skin/4 each: the list holds every pair within 2h) and that
    # particle drifts across the plane; the rates evaluated there, in the build's order
    melt = sim.mobile[:n].view(bool)
    p.x[:n][melt] += rng.uniform(-5e-6, 5e-6, (int(melt.sum()), 3))
    p.x[i, 0] = -5e-6
    x_cross = p.x[i] * np.array([-1.0, 1.0, 1.0])  # where the fold-back puts it
    x_before = p.x[:n].copy()
    _evaluate(sim, sim.a, sim.drho, sim.dh, sim.dS)
    assert sim.term("recoil").last_force_N > 0.0, "nothing evaporates: no recoil to carry"
    # the build: reordered rows, the particle folded back, new ghosts; the rates carried
    _with_ghost_rows(Simulation._rebuild_neighbours)(sim)
    sim._mirror_rates()
    carried = sim.a.copy(), sim.drho.copy(), sim.dh.copy()
    pa = sim.with_ghosts()
    moved_rows = np.count_nonzero(np.any(pa.x[:n] != x_before, axis=1))
    assert moved_rows > 0.9 * n, f"the build moved {moved_rows} of {n} rows"
    assert pa.n > n, "no ghosts"
    fresh = _fresh(sim)
    for name, c, f in zip(("a", "drho", "dh"), carried, fresh):
        scale = np.abs(f).max()
        assert scale > 0.0
        assert np.abs(c - f).max() <= ROUND_OFF * scale, (name, np.abs(c - f).max() / scale)
        # the ghost rows hold their sources' rates, not zeros
        assert np.abs(f[n:]).max() > 1e-3 * scale, name
    # the folded-back particle's a_x changed sign with it: without that the carry would
    # be off by 2 |a_x|, far above the round-off
    j = int(np.flatnonzero(np.all(np.abs(pa.x[:n] - x_cross) < 1e-12, axis=1))[0])
    assert abs(fresh[0][j, 0]) > 1e3 * ROUND_OFF * np.abs(fresh[0]).max()
    assert np.sign(carried[0][j, 0]) == np.sign(fresh[0][j, 0])


def test_heat_source_replacement_is_a_full_evaluation_bit_for_bit():
    sim, rng = _weld_like()
    n = sim.n_real
    _evaluate(sim, sim.a, sim.drho, sim.dh, sim.dS)
    sim._rates_valid = True
    recoil = sim.term("recoil")
    force_before, a_before = recoil.last_force_N, sim.a.copy()
    # new sources: the evaporating layer gets twice the power, the others are shuffled
    q = sim.particles.q_source[:n].copy()
    q = np.where(q >= 5e10, 1e11, rng.permutation(q))
    sim.set_heat_source(q, keep_rates=True)
    assert sim._heat_pending and sim._rates_valid
    _with_ghost_rows(Simulation._replace_heat_sources)(sim)
    replaced = sim.a.copy(), sim.drho.copy(), sim.dh.copy()
    force_after = recoil.last_force_N
    fresh = _fresh(sim)
    for name, c, f in zip(("a", "drho", "dh"), replaced, fresh):
        assert np.array_equal(c, f), (name, np.abs(c - f).max())
    assert recoil.last_force_N == force_after
    # the recoil read the new dh: the force and a changed (a dh-only update would be wrong)
    assert force_after > 1.5 * force_before
    assert not np.array_equal(a_before, replaced[0])


def test_replacement_falls_back_to_an_evaluation():
    """Rates not valid, or without reuse_rates: set_heat_source(keep_rates=True) asks for a
    full evaluation, as before."""
    sim, _ = _weld_like(reuse=False)
    sim.set_heat_source(sim.particles.q_source.copy(), keep_rates=True)
    assert not sim._rates_valid and not sim._heat_pending
    sim, _ = _weld_like()
    sim.refresh_masks()  # e.g. a phase change after the step
    sim.set_heat_source(sim.particles.q_source.copy(), keep_rates=True)
    assert not sim._rates_valid and not sim._heat_pending


def _count_evaluations(sim):
    count = {"n": 0}
    evaluate = sim._evaluate

    def counted(*a, **k):
        count["n"] += 1
        return evaluate(*a, **k)

    sim._evaluate = counted
    return count


def test_steps_after_builds_take_one_evaluation_and_resume_bit_for_bit():
    """With reuse_rates every step evaluates once, but for those that start with rates made
    invalid (a phase change, a deletion); without it a build adds one; a run resumed from its
    state steps on bit for bit."""
    counts = {}
    for reuse in (False, True):
        sim, _ = _weld_like(reuse)
        b0, c = sim.stats.neighbour_builds, _count_evaluations(sim)
        invalid = 0
        for _ in range(25):
            invalid += not sim._rates_valid
            sim.advance()
        counts[reuse] = (sim.stats.neighbour_builds - b0, c["n"], invalid)
    builds, evaluations, invalid = counts[True]
    assert builds >= 3, counts
    assert evaluations == 25 + invalid, counts
    builds, evaluations, invalid = counts[False]
    assert builds >= 3 and evaluations >= 25 + invalid + 1, counts
    sim, _ = _weld_like()
    for _ in range(8):
        sim.advance()
    state = {k: v.copy() for k, v in sim.state().items()}
    again = Simulation.from_state(_scene(), state, sim.stats.as_dict())
    for _ in range(12):
        sim.advance()
        again.advance()
    sa, sb = sim.state(), again.state()
    for key in sa:
        assert np.array_equal(sa[key], sb[key]), key


def test_reuse_rates_key_is_checked():
    with pytest.raises(SceneError, match="solver.reuse_rates"):
        scene_from_dict({"version": 1, "name": "x", "dim": 3, "end_time": 1e-3,
                         "material": "iron", "solver": {"dx": 5e-5, "reuse_rates": "yes"},
                         "box": [{"kind": "solid", "lower": [0, 0, 0], "upper": [1e-4] * 3}]})
    with pytest.raises(SceneError, match="solver.reuse_rates.*elastic"):
        scene_from_dict({"version": 1, "name": "x", "dim": 3, "end_time": 1e-3,
                         "material": "iron", "physics": {"solid": "elastic", "fluid": False},
                         "solver": {"dx": 5e-5, "reuse_rates": True},
                         "box": [{"kind": "solid", "lower": [0, 0, 0], "upper": [1e-4] * 3}]})


@pytest.mark.slow
def test_coupled_quarter_weld_resumes_bit_for_bit(tmp_path):
    """The tiny quarter spot weld with reuse_rates, through the runner's exchange loop: run to
    0.2 ms, and to 0.1 ms then resumed from that checkpoint to 0.2 ms: the same final state
    bit for bit (each window starts with a full evaluation; builds and re-deposits between)."""
    from pathlib import Path

    from sph_server.base.scene import load_scene
    from sph_server.run.output import read_checkpoint
    from sph_server.run.runner import CoupledRun
    from tests.direct_exchange import DirectExchange

    src = (Path(__file__).resolve().parents[2] / "tests/data/tiny_spot_weld_quarter.toml").read_text()
    text = (src.replace("[solver]\n", "[solver]\nreuse_rates = true\n")
               .replace("interval = 1.0e-4\n", "interval = 1.0e-4\ncheckpoint_interval = 1.0e-4\n", 1)
               .replace("exchange_interval_s = 1.0e-4", "exchange_interval_s = 2.5e-5"))
    assert "reuse_rates = true" in text and "checkpoint_interval" in text
    full, part = tmp_path / "full.toml", tmp_path / "part.toml"
    full.write_text(text)
    part.write_text(text.replace("end_time = 2.0e-4", "end_time = 1.0e-4"))
    counts = {"replaced": 0}

    def run(scene_path, out, resume=False):
        r = CoupledRun(load_scene(scene_path), out, resume=resume)
        replace = r.sim._replace_heat_sources

        def counted():
            counts["replaced"] += 1
            return replace()

        r.sim._replace_heat_sources = counted
        r.run(DirectExchange(r), None)
        return r.sim

    a = run(full, tmp_path / "a")
    assert a.reuse_rates and a.stats.neighbour_builds > 2 and counts["replaced"] > 0, counts
    run(part, tmp_path / "b")
    run(full, tmp_path / "b", resume=True)
    sa, _ = read_checkpoint(tmp_path / "a" / "checkpoint.npz")
    sb, _ = read_checkpoint(tmp_path / "b" / "checkpoint.npz")
    assert sa.keys() == sb.keys()
    for key in sa:
        assert np.array_equal(sa[key], sb[key]), key
