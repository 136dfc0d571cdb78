"""The conduction geometry kept for rows whose neighbours did not move, and the rigid rows'
listed pairs (``sph_server.terms.conduction``): a melting plate steps bit for bit as with every
row's planes, normalisation and pair sums recomputed at every evaluation."""

import numpy as np
import pytest

from sph_server.base.scene import scene_from_dict
from sph_server.solver.simulation import Simulation


def _scene(symmetry):
    lo = [0.0, 0.0, -4e-4] if symmetry else [-5e-4, -5e-4, -4e-4]
    d = {"version": 1, "name": "rigid_rows", "dim": 3, "end_time": 1e-3, "material": "iron",
         "physics": {"fluid": True, "heat_conduction": True, "gravity": True,
                     "phase_change": True},
         "fluid": {"c0": 50.0, "rho0": 7874.0},
         "solver": {"dx": 5e-5, "skin_factor": 0.25},
         # a cold plate with a molten block on it, thrown about (_heated)
         "box": [{"kind": "solid", "lower": lo, "upper": [5e-4, 5e-4, -1e-4],
                  "temperature": 300.0},
                 {"kind": "solid", "lower": [0.0 if symmetry else -1e-4, 0.0 if symmetry else -1e-4, -1e-4],
                  "upper": [1e-4, 1e-4, 1e-4], "temperature": 2300.0}]}
    if symmetry:
        d["domain"] = {"symmetry": ["x", "y"]}
    return scene_from_dict(d)


def _no_reuse(sim):
    """Make ``sim`` recompute every row's geometry and pair sums at every evaluation."""
    cond = sim.term("conduction")
    cond.carry = False  # nor carried across a build
    add = cond.add_rates

    def every_row(s, r):
        s._geometry_valid = False
        add(s, r)
        cond.pairs = (np.zeros(0, dtype=np.int8),) + tuple(cond.pairs[1:])

    cond.add_rates = every_row


def _heated(sim):
    """The melt moves at up to 2 m/s (so the list is rebuilt) and its heat flows out."""
    sim.advance()  # the block's phase is liquid from the first phase change on
    p = sim.particles
    melt = sim.mobile[: p.n].view(bool)
    v = np.random.default_rng(1).uniform(-2.0, 2.0, (int(melt.sum()), 3))
    p.v[melt] = v
    sim.refresh()


def _list_every_row(sim):
    """List the pairs of every rigid row, also those next to the melt (which then drop out
    of use as the melt reaches them: what the test checks)."""
    cond = sim.term("conduction")
    list_pairs = cond._list_pairs

    def every(s):
        cond._pending_want[:] = 1
        list_pairs(s)

    cond._list_pairs = every


@pytest.mark.parametrize("symmetry, list_all", [(False, False), (False, True), (True, True)])
def test_kept_rows_step_bit_for_bit(symmetry, list_all):
    a = Simulation.from_scene(_scene(symmetry))
    b = Simulation.from_scene(_scene(symmetry))
    _no_reuse(b)
    if list_all:
        _list_every_row(a)
    _heated(a)
    _heated(b)
    cond = a.term("conduction")
    used, partial, carried = 0, 0, np.zeros(3, dtype=int)
    for _ in range(80):
        a.advance()
        b.advance()
        carried = np.maximum(carried, cond.carried[:3])
        used = max(used, int(np.count_nonzero(cond.pairs[0])))
        st = cond.static
        if st.n_moved > 0:
            partial = max(partial, int(np.count_nonzero(st.near2 == 0)))
    assert np.count_nonzero(a.mobile) > 0, "nothing melted: the test reuses nothing"
    assert a.stats.neighbour_builds > 1 and used > 0 and partial > 0
    # planes, normalisations and pairs were carried across a build (not all recomputed)
    assert np.all(carried > 0), carried
    sa, sb = a.state(), b.state()
    for key in sa:
        assert np.array_equal(sa[key], sb[key]), key
    assert np.array_equal(a.dh, b.dh) and np.array_equal(a.a, b.a)


def test_same_support_marks_exactly_the_unchanged_rows():
    """same_support: a row is marked where its entries within 2h hold the reference's bits
    in the reference's order, and not where a particle within 2h moved (by one ulp), where
    the order of its entries differs, or where its origin row is not ``ok``."""
    from sph_server.base.kernels import support_radius2
    from sph_server.base.neighbours import build_cell_list
    from sph_server.heat.conduction_cache import same_support

    g = np.arange(6) * 1e-5
    x = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T.copy()
    n = x.shape[0]
    h = 1.3e-5
    m, rho = np.full(n, 7.9e-12), np.full(n, 7874.0)
    bc = np.zeros(n, dtype=np.int8)
    e2, e1 = np.zeros((0, 3)), np.zeros(0)
    start, idx = build_cell_list(x, 2 * h + 0.5e-5)
    ref = (x.copy(), m.copy(), rho.copy(), bc.copy(), e2, e1, start, idx.copy())
    origin = np.arange(n, dtype=np.int64)
    ok = np.ones(n, dtype=np.int8)
    out = np.empty(n, dtype=np.int8)
    r2max = support_radius2(h)
    assert same_support((x, m, rho, bc, e2, e1, start, idx), ref, origin, ok, r2max, False, out) == n
    x2 = x.copy()
    x2[100, 2] = np.nextafter(x2[100, 2], 1.0)
    same_support((x2, m, rho, bc, e2, e1, start, idx), ref, origin, ok, r2max, False, out)
    d2 = ((x - x[100]) ** 2).sum(axis=1)
    assert np.array_equal(out == 0, d2 < r2max)  # row 100 and every row with it within 2h
    idx2 = idx.copy()
    row = idx2[start[7]:start[8]]
    row[:] = row[::-1]
    same_support((x, m, rho, bc, e2, e1, start, idx2), ref, origin, ok, r2max, False, out)
    assert np.flatnonzero(out == 0).tolist() == [7]
    ok[3] = 0
    same_support((x, m, rho, bc, e2, e1, start, idx), ref, origin, ok, r2max, False, out)
    assert np.flatnonzero(out == 0).tolist() == [3]
