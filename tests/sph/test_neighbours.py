"""Cell-list neighbour search against the brute-force reference."""

import numpy as np
import pytest

from sph_server.base.neighbours import brute_force_neighbours, build_cell_list, cell_order


def _rows(start, idx):
    return [sorted(idx[start[i]:start[i + 1]].tolist()) for i in range(start.shape[0] - 1)]


def _check(x, radius):
    s1, i1 = build_cell_list(x, radius)
    s0, i0 = brute_force_neighbours(x, radius)
    assert s1.dtype == np.int64 and i1.dtype == np.int32
    assert s1.shape == (x.shape[0] + 1,)
    assert _rows(s1, i1) == _rows(s0, i0)
    return s0, i0


@pytest.mark.parametrize("dim", [2, 3])
def test_random_set(dim):
    rng = np.random.default_rng(1)
    x = rng.uniform(-1.0, 2.0, size=(1500, dim))
    s, _ = _check(x, 0.21)
    assert s[-1] > 1500  # the test actually has neighbours to find


@pytest.mark.parametrize("dim", [2, 3])
def test_clustered_set(dim):
    rng = np.random.default_rng(2)
    centres = rng.uniform(0, 10, size=(5, dim))
    x = np.concatenate([c + rng.normal(scale=0.05, size=(300, dim)) for c in centres])
    x = np.concatenate([x, rng.uniform(0, 10, size=(100, dim))])  # sparse background
    _check(x, 0.1)


@pytest.mark.parametrize("dim", [2, 3])
def test_degenerate_all_in_one_cell(dim):
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 0.01, size=(400, dim))
    s, _ = _check(x, 1.0)
    assert np.all(np.diff(s) == 399)  # everyone sees everyone else
    # coincident points are neighbours too (r = 0 < radius), but never themselves
    xc = np.zeros((7, dim))
    s, i = _check(xc, 0.5)
    assert np.all(np.diff(s) == 6)


def test_pairs_exactly_at_radius_are_excluded():
    x = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]])
    s, i = build_cell_list(x, 0.5)
    assert s[-1] == 0  # |x_i - x_j| < radius, strictly


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="shape"):
        build_cell_list(np.zeros((4, 4)), 1.0)
    with pytest.raises(ValueError, match="radius"):
        build_cell_list(np.zeros((4, 3)), 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        build_cell_list(np.array([[0.0, np.nan]]), 1.0)


def test_cell_order_is_a_permutation_that_groups_cells():
    rng = np.random.default_rng(4)
    x = rng.uniform(0, 1, size=(500, 3))
    order = cell_order(x, 0.1)
    assert sorted(order.tolist()) == list(range(500))
    _check(x[order], 0.1)


@pytest.mark.parametrize("n_rows", [None, 1500])
def test_one_pass_build_gives_the_two_pass_list(n_rows):
    """With one numba thread and a buffer, the list is written in one pass
    (``_fill_serial``): the same arrays as the parallel count + fill; a buffer too small for
    it falls back to the two passes (same list, a new array)."""
    import numba

    x = np.random.default_rng(3).uniform(0.0, 1.0, (2000, 3))
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        s1, i1 = build_cell_list(x, 0.12, np.empty(10**6, dtype=np.int32), n_rows)
        small = np.empty(100, dtype=np.int32)
        s3, i3 = build_cell_list(x, 0.12, small, n_rows)
    finally:
        numba.set_num_threads(threads)
    s2, i2 = build_cell_list(x, 0.12, None, n_rows)  # no buffer: the two passes
    assert np.array_equal(s1, s2) and np.array_equal(i1, i2)
    assert np.array_equal(s3, s2) and np.array_equal(i3, i2) and not np.shares_memory(i3, small)
    if n_rows is not None:
        assert s1[n_rows] == s1[-1]  # the rows past n_rows are empty
