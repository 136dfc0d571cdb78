"""Neighbour-list build time against a textbook cell list, measured in the same run.

    python benchmarks/neighbour_build.py [--side 30] [--threads 1]

A jittered cubic lattice of side³ particles (spacing dx, jitter 5 % dx), search radius
2h + skin = 3.25 dx (h/dx = 1.3, skin factor 0.25 of the weld scenes). ``keyhole`` is
``sph_server.base.neighbours.build_cell_list`` (cells of radius/2, 5³ block, x-contiguous ranges);
``reference`` is the textbook cell list (cells of edge = radius, 3³ block, one cell at a
time, count and fill passes) written here with the same numba options. Both give the same
pairs (checked); best of 5 builds after a warm-up.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit, prange

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


@njit(cache=True)
def _ref_row(i, x, r2, lo, edge, nc, cell_start, cell_particles, out, pos, write):
    c = np.zeros(3, dtype=np.int64)
    for d in range(3):
        c[d] = min(int((x[i, d] - lo[d]) / edge), nc[d] - 1)
    count = 0
    for dz in range(-1, 2):
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                cx, cy, cz = c[0] + dx, c[1] + dy, c[2] + dz
                if cx < 0 or cy < 0 or cz < 0 or cx >= nc[0] or cy >= nc[1] or cz >= nc[2]:
                    continue
                key = cx + nc[0] * (cy + nc[1] * cz)
                for k in range(cell_start[key], cell_start[key + 1]):
                    j = cell_particles[k]
                    if j == i:
                        continue
                    s = 0.0
                    for d in range(3):
                        t = x[i, d] - x[j, d]
                        s += t * t
                    if s < r2:
                        if write:
                            out[pos + count] = j
                        count += 1
    return count


@njit(cache=True, parallel=True)
def _ref_count(x, r2, lo, edge, nc, cs, cp, counts):
    dummy = np.empty(0, dtype=np.int32)
    for i in prange(x.shape[0]):
        counts[i] = _ref_row(i, x, r2, lo, edge, nc, cs, cp, dummy, 0, False)


@njit(cache=True, parallel=True)
def _ref_fill(x, r2, lo, edge, nc, cs, cp, start, out):
    for i in prange(x.shape[0]):
        _ref_row(i, x, r2, lo, edge, nc, cs, cp, out, start[i], True)


def reference_build(x, radius):
    from sph_server.base.neighbours import _bin_particles, cell_keys

    n = x.shape[0]
    keys = np.empty(n, dtype=np.int64)
    lo, edge, nc = cell_keys(x, radius, 4 * n + 64, keys)
    total = int(nc.prod())
    cs = np.empty(total + 1, dtype=np.int64)
    cp = np.empty(n, dtype=np.int64)
    _bin_particles(keys, total, cs, cp)
    counts = np.empty(n, dtype=np.int64)
    _ref_count(x, radius * radius, lo, edge, nc, cs, cp, counts)
    start = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=start[1:])
    out = np.empty(int(start[-1]), dtype=np.int32)
    _ref_fill(x, radius * radius, lo, edge, nc, cs, cp, start, out)
    return start, out


def _best(fn, reps=5):
    fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def main(argv=None):
    import numba

    from sph_server.base.neighbours import build_cell_list, cell_order

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--side", type=int, default=30)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    numba.set_num_threads(a.threads)
    dx = 40e-6
    g = np.arange(a.side) * dx
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    x = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    x += np.random.default_rng(0).normal(0.0, 0.05 * dx, x.shape)
    r = 3.25 * dx
    x = np.ascontiguousarray(x[cell_order(x, r)])
    s1, i1 = build_cell_list(x, r)
    s2, i2 = reference_build(x, r)
    same = all(np.array_equal(np.sort(i1[s1[k]:s1[k + 1]]), np.sort(i2[s2[k]:s2[k + 1]]))
               for k in range(0, x.shape[0], 97)) and np.array_equal(s1, s2)
    t_k = _best(lambda: build_cell_list(x, r))
    t_r = _best(lambda: reference_build(x, r))
    print(f"{x.shape[0]} particles, {i1.shape[0] / x.shape[0]:.1f} neighbours each, "
          f"{a.threads} thread(s), same pairs: {same}")
    print(f"keyhole build_cell_list {t_k * 1e3:.1f} ms, reference {t_r * 1e3:.1f} ms, "
          f"ratio {t_r / t_k:.2f}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
