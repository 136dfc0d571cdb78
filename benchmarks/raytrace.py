"""Ray-tracer throughput: the whole tracer against raw Embree on the same rays.

A keyhole-shaped surface of revolution (a deep cavity of aspect ratio 5 in a flat plate, with
a small ripple so that rays do not repeat symmetric paths) is traced with an iron table at
2500 K (liquid, A0 ≈ 0.30), a Gaussian beam, 10⁶ rays and up to 50 reflections.

Reported per mesh size:
- tracer: ray segments cast (every bounce) / wall time of ``trace`` (sampling, Embree, Fresnel,
  reflection, tallies, all included).
- raw Embree: the same segments (recorded from a traced run) fed to ``EmbreeScene.run(...,
  output=1)`` — what the tracer asks for — split over the same threads, timed alone; and
  ``EmbreeScene.run`` with ids only.
- Best of ``--repeat`` alternating runs of each (the machine may be shared).

    python benchmarks/raytrace.py                       # 20k and 200k triangles, 1e6 rays
    python benchmarks/raytrace.py --triangles 20000 --rays 200000
    python benchmarks/raytrace.py --work-precision      # error vs time, random vs Sobol
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from raytracer_client.beam import Beam
from raytracer_client.optics import OpticsTable
from raytracer_client.tracer import trace


def keyhole_mesh(n_triangles: int, radius=150e-6, depth=750e-6, plate_radius=600e-6, seed=0):
    """Keyhole cavity in a plate as a surface of revolution, about ``n_triangles`` triangles.

    Profile: wall r(z) = radius·√(1 + z/depth) from the bottom (z = −depth) to the rim, then
    the flat plate out to plate_radius; 3 % radial ripple in angle and depth. Returns
    (m, 3, 3) float64, m.
    """
    n_theta = int(round(np.sqrt(n_triangles / 2 / 1.6)))
    n_prof = int(round(n_triangles / 2 / n_theta))
    n_wall = int(0.8 * n_prof)
    s = np.linspace(0.0, 1.0, n_wall + 1)
    z_wall = -depth * (1.0 - s) ** 1.5
    r_wall = radius * np.sqrt(np.maximum(1.0 + z_wall / depth, 0.0))
    r_flat = np.linspace(radius, plate_radius, n_prof - n_wall + 1)[1:]
    r = np.concatenate([r_wall, r_flat])
    z = np.concatenate([z_wall, np.zeros_like(r_flat)])
    th = np.linspace(0.0, 2.0 * np.pi, n_theta + 1)[:-1]
    ripple = 1.0 + 0.03 * np.sin(5 * th[None, :] + 20 * z[:, None] / depth)
    rr = r[:, None] * ripple
    pts = np.stack([rr * np.cos(th), rr * np.sin(th), np.broadcast_to(z[:, None], rr.shape)], -1)
    nxt = np.roll(np.arange(n_theta), -1)
    a, b = pts[:-1], pts[:-1][:, nxt]
    c, d = pts[1:][:, nxt], pts[1:]
    tri = np.concatenate([np.stack([a, b, c], 2), np.stack([a, c, d], 2)], 1).reshape(-1, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return tri[area > 0.0]  # drop the apex ring's zero-area triangles


def raw_embree_rate(tri, batches, n_threads, output):
    """Segments per second of embreex EmbreeScene.run alone on the recorded batches."""
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    lo, hi = tri.reshape(-1, 3).min(0), tri.reshape(-1, 3).max(0)
    scaled = ((tri - 0.5 * (lo + hi)) / (hi - lo).max()).astype(np.float32)
    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene, scaled)
    pool = ThreadPoolExecutor(n_threads)
    kw = {"output": 1} if output else {}

    def run(o, d):
        bounds = np.linspace(0, len(o), n_threads + 1).astype(int)
        return list(pool.map(lambda ab: scene.run(o[ab[0]:ab[1]], d[ab[0]:ab[1]], **kw),
                             zip(bounds[:-1], bounds[1:])))

    run(*batches[0])  # warm up (BVH build happens at the first query)
    n = 0
    t0 = time.perf_counter()
    for o, d in batches:
        run(o, d)
        n += len(o)
    dt = time.perf_counter() - t0
    pool.shutdown()
    return n / dt, n, dt


def bench(n_triangles, n_rays, max_reflections, n_threads, repeat=3, seed=0):
    tri = keyhole_mesh(n_triangles)
    table = OpticsTable.builtin("iron")
    beam = Beam(3000.0, 300e-6)
    temp = np.full(len(tri), 2500.0)
    kw = dict(n_rays=n_rays, max_reflections=max_reflections, seed=seed, n_threads=n_threads)
    trace(tri, temp, beam, table, **{**kw, "n_rays": 1000})  # numba compile / cache load
    log = []
    trace(tri, temp, beam, table, **kw, _ray_log=log)
    # the machine is shared: alternate tracer and raw runs, keep the best of each
    res, raw1, dt1, raw0, dt0 = None, 0.0, 0.0, 0.0, 0.0
    for _ in range(repeat):
        r = trace(tri, temp, beam, table, **kw)
        if res is None or r.wall_time_s < res.wall_time_s:
            res = r
        rate1, n1, t1 = raw_embree_rate(tri, log, n_threads, output=True)
        if rate1 > raw1:
            raw1, dt1 = rate1, t1
        rate0, _, t0 = raw_embree_rate(tri, log, n_threads, output=False)
        if rate0 > raw0:
            raw0, dt0 = rate0, t0
    assert n1 == res.n_segments
    rate = res.n_segments / res.wall_time_s
    return {
        "n_triangles": int(len(tri)),
        "n_rays": n_rays,
        "max_reflections": max_reflections,
        "n_threads": n_threads,
        "repeat": repeat,
        "segments": res.n_segments,
        "hits_per_ray": res.n_hits / n_rays,
        "absorptance": res.absorptance,
        "lost_fraction": res.lost_W / res.incident_W,
        "balance_residual": res.balance_residual,
        "n_self_hits": res.n_self_hits,
        "tracer_wall_s": res.wall_time_s,
        "tracer_engine_s": res.engine_time_s,
        "tracer_rate_per_s": rate,
        "raw_embree_output1_s": dt1,
        "raw_embree_output1_rate_per_s": raw1,
        "raw_embree_ids_s": dt0,
        "raw_embree_ids_rate_per_s": raw0,
        "tracer_over_raw": rate / raw1,
    }


def work_precision(seeds=12):
    """RMS error of the absorbed power against trace time, random vs Sobol.

    Gaussian beam (w = 100 µm) on a square plate of half-width 0.8 w with A = 0.5: the exact
    absorbed fraction is A·erf(0.8 √2)² (the plate's share of the Gaussian).
    """
    from scipy.special import erf

    from raytracer_client.optics import ConstantAbsorptivity

    w, A = 1e-4, 0.5
    h = 0.8 * w
    tri = np.array([[[-h, -h, 0], [h, -h, 0], [h, h, 0]], [[-h, -h, 0], [h, h, 0], [-h, h, 0]]])
    exact = A * erf(0.8 * np.sqrt(2)) ** 2
    beam = Beam(1.0, 2 * w)
    rows = []
    for sampling in ("random", "sobol"):
        for n in (1024, 4096, 16384, 65536, 262144, 1048576):
            err, times = [], []
            for s in range(seeds):
                r = trace(tri, 300.0, beam, ConstantAbsorptivity(A), n_rays=n, seed=s,
                          sampling=sampling)
                err.append(r.absorbed_W - exact)
                times.append(r.wall_time_s)
            rows.append({"sampling": sampling, "n_rays": n,
                         "rms_error": float(np.sqrt(np.mean(np.square(err)))),
                         "median_time_s": float(np.median(times))})
    for sampling in ("random", "sobol"):
        sel = [r for r in rows if r["sampling"] == sampling]
        slope = np.polyfit(np.log([r["n_rays"] for r in sel]),
                           np.log([r["rms_error"] for r in sel]), 1)[0]
        print(f"{sampling}: error ~ N^{slope:.2f}")
        for r in sel:
            print(f"  N={r['n_rays']:>8}  rms error {r['rms_error']:.2e}  time {r['median_time_s'] * 1e3:8.2f} ms")
    return rows


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--triangles", type=int, nargs="+", default=[20_000, 200_000])
    p.add_argument("--rays", type=int, default=1_000_000)
    p.add_argument("--max-reflections", type=int, default=50)
    p.add_argument("--threads", type=int, default=len(os.sched_getaffinity(0)))
    p.add_argument("--repeat", type=int, default=3, help="best of this many runs of each")
    p.add_argument("--json", help="write the rows to this file")
    p.add_argument("--work-precision", action="store_true",
                   help="only the random-vs-Sobol error/time study")
    args = p.parse_args()
    if args.work_precision:
        rows = work_precision()
        if args.json:
            with open(args.json, "w") as fh:
                json.dump(rows, fh, indent=2)
        return
    rows = []
    print(f"# {platform.processor() or platform.machine()}, {args.threads} threads")
    print(f"{'triangles':>10} {'segments':>10} {'hits/ray':>8} {'A':>6} {'tracer M/s':>10}"
          f" {'raw run(output=1) M/s':>22} {'raw ids M/s':>11} {'ratio':>6}")
    for n in args.triangles:
        r = bench(n, args.rays, args.max_reflections, args.threads, args.repeat)
        rows.append(r)
        print(f"{r['n_triangles']:>10} {r['segments']:>10} {r['hits_per_ray']:>8.2f}"
              f" {r['absorptance']:>6.3f} {r['tracer_rate_per_s'] / 1e6:>10.2f}"
              f" {r['raw_embree_output1_rate_per_s'] / 1e6:>22.2f}"
              f" {r['raw_embree_ids_rate_per_s'] / 1e6:>11.2f} {r['tracer_over_raw']:>6.2f}",
              flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=2)


if __name__ == "__main__":
    main()
