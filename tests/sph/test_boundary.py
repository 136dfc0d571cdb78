"""Adami wall extrapolation: the row-restricted kernel against the every-row reference."""

import numpy as np

from sph_server.fluid.boundary import (boundary_rows_near_liquid, extrapolate_boundary,
                                 extrapolate_boundary_rows)
from sph_server.base.kernels import WENDLAND_C2, kernel_sigma
from sph_server.base.neighbours import build_cell_list


def _pool_on_wall(seed, no_slip):
    """A jittered lattice: wall rows below, a liquid blob in one corner, solid elsewhere."""
    rng = np.random.default_rng(seed)
    dx, h = 1.0, 1.3
    g = np.stack(np.meshgrid(*[np.arange(12.0)] * 3, indexing="ij"), -1).reshape(-1, 3)
    x = g * dx + rng.normal(0.0, 0.05, g.shape)
    mobile = (np.linalg.norm(g - [3, 3, 8], axis=1) < 3.5).astype(np.int8)
    v = rng.normal(0.0, 1.0, x.shape) * mobile[:, None]
    rho = 1000.0 + rng.normal(0.0, 5.0, len(x))
    p = 1e3 * rng.normal(0.0, 1.0, len(x))
    start, idx = build_cell_list(x, 2.6 * h * 1.25)
    return x, v, rho, p, mobile, start, idx, h, no_slip


def test_rows_restricted_equal_reference_bit_for_bit():
    for seed, no_slip in ((0, True), (1, False)):
        x, v, rho, p, mobile, start, idx, h, no_slip = _pool_on_wall(seed, no_slip)
        sig = kernel_sigma(h, 3, WENDLAND_C2)
        g = np.array([0.0, 0.0, -9.81])
        n = len(x)
        outs = []
        for restricted in (False, True):
            pp = p.copy()
            rho_eff = np.full(n, -1.0)
            v_visc = np.full((n, 3), -1.0)
            args = (h, WENDLAND_C2, sig, g, 1000.0, 2e5, 7.0, 0.0, no_slip, pp, rho_eff, v_visc)
            if restricted:
                rows = boundary_rows_near_liquid(mobile, start, idx)
                extrapolate_boundary_rows(x, v, rho, pp, mobile, rows, start, idx, *args)
            else:
                extrapolate_boundary(x, v, rho, pp, mobile, start, idx, *args)
            outs.append((pp, rho_eff, v_visc))
        for ref, got in zip(*outs):
            np.testing.assert_array_equal(got, ref)
        # the restriction is real: most boundary rows have no liquid in reach
        rows = boundary_rows_near_liquid(mobile, start, idx)
        assert 0 < len(rows) < 0.5 * np.count_nonzero(mobile == 0)
        # and the listed rows are exactly the boundary rows with a liquid neighbour in the list
        brute = [i for i in range(n) if not mobile[i]
                 and np.any(mobile[idx[start[i]:start[i + 1]]])]
        np.testing.assert_array_equal(rows, brute)
