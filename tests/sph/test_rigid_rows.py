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

    def every(s, norm=None, p=None):
        cond._pending_want[:] = 1
        list_pairs(s, norm, p)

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


def test_pairs_pass_normalises_as_laplacian_normalisation():
    """rigid_pairs' ``norm`` (the normalisation computed in the pass that lists the pairs,
    after a build): bit for bit the values of laplacian_normalisation on every requested row,
    the other rows untouched, and the same pair lists as without it — on a shaken lattice
    with free surfaces (mirror terms), an adiabatic and a fixed particle, and masses that
    differ from row to row."""
    from sph_server.base.kernels import WENDLAND_C2, kernel_sigma
    from sph_server.base.neighbours import build_cell_list
    from sph_server.heat.conduction_cache import rigid_pairs
    from sph_server.heat.heat_conduction import laplacian_normalisation, surface_planes

    rng = np.random.default_rng(5)
    ax = np.arange(8) + 0.5
    x = np.array(np.meshgrid(ax, ax, ax, indexing="ij")).reshape(3, -1).T.copy()
    x += rng.uniform(-0.15, 0.15, x.shape)
    n = x.shape[0]
    h = 1.3
    m, rho = rng.uniform(0.8, 1.2, n), rng.uniform(0.95, 1.05, n)
    bc = np.zeros(n, dtype=np.int8)
    bc[10], bc[200] = 2, 1  # adiabatic, fixed
    start, idx = build_cell_list(x, 2 * h * 1.1)
    sig = kernel_sigma(h, 3, WENDLAND_C2)
    pn, pd = np.empty((n, 3)), np.empty(n)
    surface_planes(x, m, rho, bc, start, idx, h, WENDLAND_C2, sig, pn, pd)
    assert np.count_nonzero(pd > 0) > 100
    want = (rng.uniform(size=n) < 0.6).astype(np.int8)
    ref_c = np.full(n, -7.0)
    laplacian_normalisation(x, m, rho, bc, pn, pd, start, idx, h, WENDLAND_C2, sig, ref_c)
    plain = rigid_pairs(x, m, rho, bc, pn, pd, start, idx, h, WENDLAND_C2, sig, want)
    c_all = np.full(n, -7.0)
    every = rigid_pairs(x, m, rho, bc, pn, pd, start, idx, h, WENDLAND_C2, sig, want,
                        norm=(None, c_all))
    assert np.array_equal(c_all.view(np.int64), ref_c.view(np.int64))
    rows = (rng.uniform(size=n) < 0.5).astype(np.int8)
    c_some = np.full(n, -7.0)
    some = rigid_pairs(x, m, rho, bc, pn, pd, start, idx, h, WENDLAND_C2, sig, want,
                       norm=(rows, c_some))
    sel = rows != 0
    assert np.array_equal(c_some[sel].view(np.int64), ref_c[sel].view(np.int64))
    assert np.all(c_some[~sel] == -7.0)
    for a, b, c in zip(plain, every, some):
        assert np.array_equal(a, b) and np.array_equal(a, c)



def test_same_support_whole_list_shortcut_marks_as_the_walk():
    """same_support's shortcut (a row whose whole list is its origin row's, particle for
    particle, none of them changed) marks exactly the rows the walk over the entries within 2h
    marks: after a renumbering of the rows, with particles moved by one ulp and in the skin,
    a changed plane, rows beyond ``origin`` (as symmetry ghosts) and an origin row not ok."""
    from sph_server.base.kernels import support_radius2
    from sph_server.base.neighbours import build_cell_list
    from sph_server.heat.conduction_cache import same_support

    rng = np.random.default_rng(4)
    g = np.arange(9) * 1e-5
    x0 = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T.copy()
    x0 += rng.uniform(-1e-6, 1e-6, x0.shape)
    n = x0.shape[0]
    h = 1.3e-5
    m0, rho0 = np.full(n, 7.9e-12), rng.uniform(7800.0, 7900.0, n)
    bc0 = np.zeros(n, dtype=np.int8)
    pn0, pd0 = rng.normal(size=(n, 3)), rng.uniform(0, 1e-5, n)
    radius = 2 * h + 0.5e-5
    start0, idx0 = build_cell_list(x0, radius)
    ref = (x0, m0, rho0, bc0, pn0, pd0, start0, idx0)
    # the rows renumbered: row r now is reference row order[r]; the last 40 rows of the
    # reference become rows without an origin (as ghosts, beyond origin's length)
    order = rng.permutation(n)
    n_map = n - 40
    origin = order[:n_map].astype(np.int64)
    x = x0[order].copy()
    m, rho, bc = m0[order].copy(), rho0[order].copy(), bc0[order].copy()
    pn, pd = pn0[order].copy(), pd0[order].copy()
    def dist(i):
        return np.sqrt(((x - x[i]) ** 2).sum(axis=1))

    # a row r away from the changes below, with a particle in its skin moved by one ulp
    rows = np.arange(n)
    r = int(np.flatnonzero((dist(5) > radius) & (dist(77) > radius) & (rows < n_map)
                           & (rows != 123))[0])
    far = int(np.flatnonzero((dist(r) > 2 * h) & (dist(r) < radius))[0])
    x[5, 0] = np.nextafter(x[5, 0], 1.0)  # within 2h of its neighbours
    x[far, 2] = np.nextafter(x[far, 2], 1.0)
    pd[77] *= 1.0 + 1e-15
    # the reference list renumbered (a build that left every row's order as it was)
    inv = np.argsort(order)
    counts = np.diff(start0)[order]
    start = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=start[1:])
    idx = np.concatenate([inv[idx0[start0[o]:start0[o + 1]]] for o in order]).astype(np.int32)
    now = (x, m, rho, bc, pn, pd, start, idx)
    ok = np.ones(n, dtype=np.int8)
    ok[order[123]] = 0
    r2max = support_radius2(h)
    for planes in (False, True):
        walk, short = np.empty(n, dtype=np.int8), np.empty(n, dtype=np.int8)
        same_support(now, ref, origin, ok, r2max, planes, walk, whole_lists=False)
        same_support(now, ref, origin, ok, r2max, planes, short)
        assert np.array_equal(walk, short), planes
        assert 0 < np.count_nonzero(short) < n_map
        assert walk[r] == 1 and walk[5] == 0 and walk[123] == 0
