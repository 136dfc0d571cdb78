"""When the neighbour list must be rebuilt (``[solver] neighbour_check``): the Verlet criterion
on each particle's own displacement (``sph_server.base.neighbours.pair_closing_bound``) keeps
every pair within 2h in the list, with symmetry ghosts and spatter, and builds less often than
the fastest-particle bound.

The kinematic tests move particles by the predictor (``x += dt v + dt^2/2 a``) with given
velocities and accelerations, build the list (radius R = 2h + skin, ghosts as
``sph_server.base.symmetry.SymmetryGhosts.build`` makes them) whenever the criterion says so,
and after every step compare the list with a brute-force search of the full mirrored body.
The same loops with a criterion loosened on purpose — the skin taken 1.5 times, a particle's
pairs with its own mirror images left unchecked, spatter rows left out of the bound — must
miss pairs: the tests can fail."""

import numpy as np
import pytest

from sph_server.base.neighbours import build_cell_list, isolated_reach, pair_closing_bound
from sph_server.base.symmetry import full_body_images, image_signs

H2 = 2.6          # 2h (dx = 1, h = 1.3 dx)
SKIN = 0.65       # skin_factor 0.25 of 2h
R = H2 + SKIN
AXES = (0, 1)


def _ghosts(x):
    """(src, image) of the ghosts of x: for every non-empty subset S of the planes, the rows
    within R of all planes of S (as ``SymmetryGhosts.build``); image = row of image_signs."""
    signs = image_signs(AXES, 3)
    src, img = [], []
    for k in range(1, signs.shape[0]):
        neg = np.flatnonzero(signs[k] < 0)
        idx = np.flatnonzero(np.all(np.abs(x[:, neg]) < R, axis=1))
        src.append(idx)
        img.append(np.full(idx.size, k))
    return np.concatenate(src), np.concatenate(img)


class _List:
    """A list built at x with ghosts, the reference of the criterion, and the check."""

    def __init__(self, x, v, a, far_rule="gap", own_images=True):
        for ax in AXES:  # fold back what crossed a plane (symmetry.fold_back)
            neg = x[:, ax] < 0.0
            x[neg, ax] *= -1.0
            v[neg, ax] *= -1.0
            a[neg, ax] *= -1.0
        n = x.shape[0]
        self.n = n
        self.src, self.img = _ghosts(x)
        signs = image_signs(AXES, 3)
        xa = np.concatenate([x, signs[self.img] * x[self.src]])
        self.start, self.idx = build_cell_list(xa, R, n_rows=n)
        self.x_ref = x.copy()
        # wrong on purpose without: a particle's pairs with its own images left unchecked
        self.planes = np.array(AXES if own_images else (), dtype=np.int64)
        self.far = np.full(n, -1.0)
        empty = np.flatnonzero(self.start[1:n + 1] == self.start[:n])
        if far_rule == "gap" and empty.size:
            isolated_reach(full_body_images(x, AXES), empty.astype(np.int64), n, H2, self.far)
        elif far_rule == "left_out":  # wrong on purpose: empty rows not bounded at all
            self.far[empty] = np.inf
        self.bound = 0.0  # the fastest-particle bound since the build

    def expires(self, x, v, a, moving, dt, criterion, loose=1.0):
        vmax = np.sqrt((v[moving != 0] ** 2).sum(axis=1)).max(initial=0.0)
        amax = np.sqrt((a[moving != 0] ** 2).sum(axis=1)).max(initial=0.0)
        step = dt * (vmax + 0.5 * dt * amax)
        if criterion == "fastest":
            return self.bound + step > 0.5 * SKIN
        s = pair_closing_bound(x, self.x_ref, v, a, moving, dt, self.planes, H2, R, self.far,
                               0.0, np.empty(self.n))
        return s > loose * SKIN

    def missing(self, x):
        """Pairs (i, image point) within 2h of a real row i that the list lacks."""
        n = self.n
        full = full_body_images(x, AXES)  # image k of row j at k n + j
        s0, i0 = build_cell_list(full, H2, n_rows=n)  # the pairs within 2h, by a fresh build
        near = np.repeat(np.arange(n), np.diff(s0[:n + 1])) * full.shape[0] + i0
        e = self.idx.astype(np.int64)
        rows = np.repeat(np.arange(n), np.diff(self.start[:n + 1]))
        k = e.copy()
        g = e[e >= n] - n
        k[e >= n] = self.img[g] * n + self.src[g]
        listed = rows * full.shape[0] + k
        return int(np.setdiff1d(near, listed).size)


def _run(x, v, a, moving, steps, criterion="pairs", **kw):
    """Step the kinematics; (builds, pairs missed over all steps)."""
    x, v, a = x.copy(), v.copy(), a.copy()
    loose = kw.pop("loose", 1.0)
    lst, builds, missed = _List(x, v, a, **kw), 1, 0
    for _ in range(steps):
        if lst.expires(x, v, a, moving, 1.0, criterion, loose):
            lst, builds = _List(x, v, a, **kw), builds + 1
        vmax = np.sqrt((v[moving != 0] ** 2).sum(axis=1)).max(initial=0.0)
        amax = np.sqrt((a[moving != 0] ** 2).sum(axis=1)).max(initial=0.0)
        lst.bound += vmax + 0.5 * amax
        m = moving != 0
        x[m] += v[m] + 0.5 * a[m]
        v[m] += a[m]
        missed += lst.missing(x)
    return builds, missed


def _block():
    """A resting lattice (spacing 1) next to both symmetry planes."""
    g = np.arange(6) + 0.5
    x = np.array(np.meshgrid(g, g, np.arange(5.0), indexing="ij")).reshape(3, -1).T.copy()
    return x, np.zeros_like(x), np.zeros_like(x), np.zeros(x.shape[0], dtype=np.int8)


def _mixed():
    """Among resting particles, one fast particle (0.11 dx a step) along a lattice row of
    the block (head-on at the particles ahead: the largest closing a displacement allows)
    and a few slower ones (0.01-0.03 dx a step, some accelerated)."""
    x, v, a, moving = _block()
    x += [4.0, 4.0, 0.0]  # away from the planes: no ghosts
    rng = np.random.default_rng(3)
    fast = rng.choice(x.shape[0], 6, replace=False)
    d = rng.normal(size=(6, 3))
    v[fast] = d / np.linalg.norm(d, axis=1)[:, None] * rng.uniform(0.01, 0.03, (6, 1))
    a[fast[:3]] = rng.normal(scale=1e-4, size=(3, 3))
    moving[fast] = 1
    x = np.concatenate([x, [[3.0, 6.7, 2.0]]])
    v = np.concatenate([v, [[0.11, 0.0, 0.0]]])
    a = np.concatenate([a, np.zeros((1, 3))])
    return x, v, a, np.concatenate([moving, [1]]).astype(np.int8)


def test_pairs_criterion_keeps_every_pair_and_builds_less():
    x, v, a, moving = _mixed()
    builds, missed = _run(x, v, a, moving, 120)
    builds_old, missed_old = _run(x, v, a, moving, 120, "fastest")
    assert missed == 0 and missed_old == 0
    assert builds < builds_old, (builds, builds_old)
    # the skin taken 1.5 times: pairs come within 2h unlisted
    assert _run(x, v, a, moving, 120, loose=1.5)[1] > 0


def test_a_particle_closing_in_on_its_own_mirror_image():
    """A particle at x = 1.7 dx (its image 3.4 dx away, outside R = 3.25 dx) runs at the
    plane x = 0: it closes in on its image at twice its speed. Taken as a pair of two
    particles (its image as a resting one) the criterion lets it close in by 2 skin; the
    own-image check must catch it."""
    x, v, a, moving = _block()
    x = np.concatenate([x + [4.0, 0.0, 0.0], [[1.7, 3.0, 3.0]]])  # the block 2.8 dx away
    v = np.concatenate([v, [[-0.05, 0.0, 0.0]]])
    a = np.concatenate([a, np.zeros((1, 3))])
    moving = np.concatenate([moving, [1]]).astype(np.int8)
    builds, missed = _run(x, v, a, moving, 60)
    assert missed == 0 and builds > 1
    assert _run(x, v, a, moving, 60, own_images=False)[1] > 0


def test_spatter_with_an_empty_row_is_held_to_its_gap():
    """Two drops with empty rows: one falls onto the block (it must trigger a build before it
    is within 2h), one flies away (it triggers fewer builds than under the plain criterion).
    Leaving such rows out of the bound altogether misses the falling drop's pairs."""
    x, v, a, moving = _block()
    x = np.concatenate([x, [[3.0, 3.0, 14.0], [3.0, 3.0, 9.0]]])
    v = np.concatenate([v, [[0.0, 0.0, -0.2], [0.0, 0.0, 0.3]]])
    a = np.concatenate([a, np.zeros((2, 3))])
    moving = np.concatenate([moving, [1, 1]]).astype(np.int8)
    builds, missed = _run(x, v, a, moving, 60)
    builds_plain, missed_plain = _run(x, v, a, moving, 60, far_rule="none")
    assert missed == 0 and missed_plain == 0
    assert builds < builds_plain, (builds, builds_plain)
    assert _run(x, v, a, moving, 60, far_rule="left_out")[1] > 0


def _sim_missing(sim):
    """Pairs within 2h of a real row that the Simulation's list lacks (full mirrored body)."""
    from sph_server.base.kernels import SUPPORT_FACTOR

    n = sim.n_real
    x = np.array(sim._real.x[:n])
    axes = sim.ghosts.axes
    signs = image_signs(axes, 3)
    img = np.array([int(np.flatnonzero(np.all(signs == s, axis=1))[0]) for s in sim.ghosts.sign],
                   dtype=np.int64)
    full = full_body_images(x, axes)
    s0, i0 = build_cell_list(full, SUPPORT_FACTOR * sim.h, n_rows=n)
    near = np.repeat(np.arange(n), np.diff(s0[:n + 1])) * full.shape[0] + i0
    e = sim.nbr_idx.astype(np.int64)
    rows = np.repeat(np.arange(n), np.diff(sim.nbr_start[:n + 1]))
    k = e.copy()
    g = e[e >= n] - n
    k[e >= n] = img[g] * n + sim.ghosts.src[g]
    return int(np.setdiff1d(near, rows * full.shape[0] + k).size)


def test_quarter_weld_steps_keep_every_pair_with_fewer_builds():
    """Through the Simulation's steps (quarter plate, symmetry ghosts, a molten block thrown
    about at 2 m/s with six particles at 15 m/s): with ``neighbour_check = "pairs"`` every
    pair within 2h of the full mirrored body is in the list after every step, and the list
    is built less often than with ``"fastest"``, while the heat sources' follow
    (``Simulation.source_epoch``) keeps the old cadence."""
    from sph_server.solver.simulation import Simulation
    from tests.sph.test_rigid_rows import _heated, _scene

    builds = {}
    for check in ("pairs", "fastest"):
        sim = Simulation.from_scene(_scene(True))
        sim.neighbour_check = check
        _heated(sim)
        p = sim.particles
        melt = np.flatnonzero(sim.mobile[: p.n])
        rng = np.random.default_rng(5)
        fast = rng.choice(melt, 6, replace=False)
        p.v[fast] = rng.normal(size=(6, 3)) * 15.0
        sim.refresh()
        b0, e0, missed = sim.stats.neighbour_builds, sim.source_epoch, 0
        for _ in range(40):
            sim.step()
            missed += _sim_missing(sim)
            # the heat sources follow at the old cadence: never more than the old bound's
            # half skin behind (with "fastest" at every build)
            if check == "pairs":
                assert sim._follow_bound <= 0.5 * sim.skin
            else:
                assert sim.source_epoch == sim.stats.neighbour_builds
        assert missed == 0, check
        if check == "pairs":
            assert sim.source_epoch - e0 > sim.stats.neighbour_builds - b0
        builds[check] = sim.stats.neighbour_builds - b0
    assert 0 < builds["pairs"] < builds["fastest"], builds


def test_pairs_resume_is_bit_for_bit():
    """A "pairs" run resumed from its state takes the same builds: the build's positions
    are in the state (``nbr_x_ref``), so both continue bit for bit."""
    import dataclasses

    from sph_server.solver.simulation import Simulation
    from tests.sph.test_rigid_rows import _heated, _scene

    sc = _scene(True)
    sc = dataclasses.replace(sc, solver=dataclasses.replace(sc.solver, neighbour_check="pairs"))
    a = Simulation.from_scene(sc)
    _heated(a)
    for _ in range(12):
        a.step()
    st = a.state()
    assert "nbr_x_ref" in st
    b = Simulation.from_state(sc, {k: np.copy(v) for k, v in st.items()}, a.stats.as_dict())
    b0 = b.stats.neighbour_builds
    for _ in range(25):
        a.step()
        b.step()
    assert a.stats.neighbour_builds == b.stats.neighbour_builds > b0
    sa, sb = a.state(), b.state()
    assert sa.keys() == sb.keys()
    for key in sa:
        assert np.array_equal(sa[key], sb[key]), key
