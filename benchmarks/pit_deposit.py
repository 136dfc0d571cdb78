"""The same pit at three spacings: the laser power the coupled pipeline gives the pit's bottom.

Issue 11, ninth pass: in the quarter spot weld the tracer's deposit per dx² on the front
particle is ~1.2 times higher at dx = 35 µm than at 50 µm at equal depth. This asks whether,
for one fixed keyhole shape, the pipeline itself (surface detection + reconstruction, ray
trace, heat-source deposit) gives the bottom particle more power per dx² at finer dx. No SPH
step is taken.

For each dx the scene ``benchmarks/scenes/dx_seeds/swq_dx35_seed1.toml`` (quarter plate,
symmetry planes x and y, 3 kW, d = 0.3 mm, 20 000 rays, its coupling keys) is built with
``[solver] dx`` replaced, as the runner builds it (``sph_server.run.loop.Run``); the particles
whose centres lie inside the cavity

    z > z0 − d(r),   r = √(x² + y²) < R            (z0: the top particles' centres)

with d(r) = D (1 − r²/R²) (``--shape paraboloid``) or a cone whose tip is rounded by a sphere of
radius ``--rounding`` (``--shape cone``; :func:`pit_depth`)
are deleted (``Simulation.delete_particles``), and the runner's own exchange
(``Run._begin_window``: ``BeamSurface.surface`` → ``encode_stl`` → the tracer in-process as
``tests.direct_exchange.DirectExchange``, i.e. ``raytracer_client.client_loop.trace_surface``
→ ``LaserHeating.deposit_sources``, eqs. 8–10) makes the heat sources. Per particle the
power is P_i = q_source,i m_i (W; with symmetry planes a simulated particle's q is the mean of
its mirror images', i.e. its power in the full body). Reported (full-body powers):

* ``absorbed``: the tracer's absorbed power; ``deposited``: Σ over the full body of P_i;
* ``P_bot/dx²``: P_i / dx² of the bottom particle — the highest particle of the lattice
  column nearest the axis (x = y = dx/2, 0.71 dx off it);
* ``col_bot/dx²``: the power of that whole column / dx² (the deposit may reach below the top);
* ``top<R/2``: mean of P_i / dx² over the highest particles of the columns within R/2 of the
  axis; ``col<R/2``: the power of those columns / (their count × dx²), i.e. the absorbed
  power per projected area over the disc r < R/2;
* ``refl``: mean reflections per ray, n_hits / n_rays − 1 (``TraceResult.n_hits``);
* ``mesh on footprint``: the reconstructed surface's absorbed power (tracer intensity × area)
  of the triangles with centroids in |x|, |y| < dx over their projected area — the bottom
  column's footprint before the deposit (the surface written to ``surfaces/surface_0000.stl`` of the run folder).

Each (dx, D) is traced with ``--seeds`` tracer seeds (the ray seed is
``surface_seed(seed, step 0)``); the table gives mean ± standard deviation over them.

The reference: the exact smooth cavity (a polar trimesh of d(r) and the flat top to
the surface's region radius, top at z0, full body, 300 K like the particles) traced with the
same optics, beam and ray count (same ``trace_surface``); per projected area, the absorbed
power of the triangles whose centroids lie in |x|, |y| < dx (the bottom column's footprint
with its three mirror images; over their projected area) and in r < R/2 (/ π R²/4).

    PYTHONPATH=$PWD python benchmarks/pit_deposit.py --dx 50 35 25 --depth 0 150 300 --seeds 1 2 3
        [--shape paraboloid|cone] [--rounding 50] [--reflection lambert] [--radius 150] [--rays 20000] [--work /work/runs/tracepit/pit] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

SCENE = ROOT / "benchmarks" / "scenes" / "dx_seeds" / "swq_dx35_seed1.toml"


def pit_scene(dx, n_rays=None, scene_path=SCENE, deposit=None):
    """The scene of ``scene_path`` with ``[solver] dx`` = dx (m) and optionally ``laser.n_rays``
    and ``coupling.deposit`` ("sources" or "vertices")."""
    from sph_server.base.scene import SceneError, scene_from_dict
    from sph_server.base.toml_files import read_toml

    doc = read_toml(Path(scene_path), SceneError, "scene")
    doc["solver"]["dx"] = float(dx)
    doc["name"] = f"pit_dx{dx * 1e6:.0f}"
    if n_rays is not None:
        doc["laser"]["n_rays"] = int(n_rays)
    if deposit is not None:
        doc.setdefault("coupling", {})["deposit"] = deposit
    return scene_from_dict(doc, str(scene_path))


def pit_depth(r, depth, radius, shape="paraboloid", rounding=50e-6):
    """Depth below z0 (m) of the cavity's surface at r (m; 0 for r >= R).

    ``paraboloid``: d = D (1 − r²/R²). ``cone``: a cone d = D_c (1 − r/R) whose tip is rounded
    by a sphere of radius ρ = ``rounding`` tangent to it (for r < r_t = ρ s / √(1 + s²),
    s = D_c/R: d = D − ρ + √(ρ² − r²)), D_c chosen so that d(0) = D, i.e.
    D = D_c + ρ − ρ √(1 + s²) (solved by bisection)."""
    r = np.asarray(r, dtype=np.float64)
    if depth <= 0:
        return np.zeros_like(r)
    if shape == "paraboloid":
        return np.where(r < radius, depth * (1.0 - (r / radius) ** 2), 0.0)
    if shape != "cone":
        raise ValueError(f"shape must be 'paraboloid' or 'cone', got {shape!r}")
    rho = rounding
    lo, hi = depth, depth + 10 * rho
    for _ in range(200):
        dc = 0.5 * (lo + hi)
        if dc + rho - rho * math.sqrt(1 + (dc / radius) ** 2) < depth:
            lo = dc
        else:
            hi = dc
    sl = dc / radius
    r_t = rho * sl / math.sqrt(1 + sl * sl)
    cap = depth - rho + np.sqrt(np.maximum(rho * rho - r * r, 0.0))
    return np.where(r < r_t, cap, np.where(r < radius, dc * (1.0 - r / radius), 0.0))


def inside_pit(x, z0, depth, radius, shape="paraboloid", rounding=50e-6):
    """(n,) bool: centres x (n, 3) m inside the cavity z > z0 − d(r), r < R (D = 0: none)."""
    if depth <= 0:
        return np.zeros(x.shape[0], dtype=np.bool_)
    r = np.hypot(x[:, 0], x[:, 1])
    return (r < radius) & (x[:, 2] > z0 - pit_depth(r, depth, radius, shape, rounding))


def inside_paraboloid(x, z0, depth, radius):
    """(n,) bool: centres x (n, 3) m inside z > z0 − D (1 − r²/R²), r < R (D = 0: none)."""
    return inside_pit(x, z0, depth, radius, "paraboloid")


class CountingExchange:
    """``tests.direct_exchange.DirectExchange`` that also keeps the tracer's ``TraceResult``
    (for ``n_hits``): ``raytracer_client.client_loop.trace`` is wrapped for the call."""

    def __init__(self, run, seed=None, reflection=None):
        from tests.direct_exchange import DirectExchange

        self.inner = DirectExchange(run)
        if seed is not None:
            self.inner.settings.seed = int(seed)
        if reflection is not None:  # "specular" (the scene's) or "lambert": a diagnostic switch
            self.inner.settings.reflection = reflection
        self.trace_result = None

    def exchange(self, step, t, stl, temperature, beam):
        import raytracer_client.client_loop as cl

        orig = cl.trace

        def keep(*a, **kw):
            self.trace_result = orig(*a, **kw)
            return self.trace_result

        cl.trace = keep
        try:
            return self.inner.exchange(step, t, stl, temperature, beam)
        finally:
            cl.trace = orig


def build_pit(dx, depth, radius, work, n_rays=None, shape="paraboloid", rounding=50e-6,
              deposit=None):
    """A ``Run`` of the pit scene at dx with the cavity's particles deleted; returns the Run."""
    from sph_server.run.loop import Run

    run = Run(pit_scene(dx, n_rays, deposit=deposit), Path(work) / f"{shape}_dx{dx * 1e6:.0f}_D{depth * 1e6:.0f}",
              force=True)
    sim = run.sim
    gone = inside_pit(sim.particles.x, run.path.z0, depth, radius, shape, rounding)
    if gone.any():
        sim.delete_particles(gone)
        sim.refresh_neighbours()
    return run


def column_stats(run, radius):
    """Per-particle powers of the run's current heat sources (module docstring)."""
    from sph_server.base import particles as P

    sim = run.sim
    p = sim.particles
    dx = sim.dx
    movable = p.kind != P.KIND_WALL
    x = p.x[movable]
    Pw = (p.q_source * p.m)[movable]
    col = np.round(x[:, :2] / dx - 0.5).astype(np.int64)   # lattice column indices
    key = col[:, 0] * 100000 + col[:, 1]
    r_col = np.hypot((col[:, 0] + 0.5) * dx, (col[:, 1] + 0.5) * dx)
    order = np.lexsort((-x[:, 2], key))                   # by column, highest first
    k_sorted = key[order]
    first = np.r_[True, k_sorted[1:] != k_sorted[:-1]]
    tops = order[first]                                    # the highest particle of each column
    col_sum = np.bincount(np.searchsorted(k_sorted[first], key), weights=Pw)
    tkey = key[tops]
    near = r_col[tops] < 0.5 * radius
    axis = int(np.argmin(r_col[tops]))
    M = run.full_factor
    return {"deposited_W": float(M * Pw.sum()),
            "P_bot_Wm2": float(Pw[tops[axis]] / dx ** 2),
            "z_bot_m": float(x[tops[axis], 2]),
            "col_bot_Wm2": float(col_sum[axis] / dx ** 2),
            "top_half_Wm2": float(Pw[tops[near]].mean() / dx ** 2),
            "col_half_Wm2": float(col_sum[near].sum() / (near.sum() * dx ** 2)),
            "n_half_columns": int(near.sum()), "tkey_axis": int(tkey[axis])}


def run_case(dx, depth, radius, seeds, work, n_rays=None, shape="paraboloid", rounding=50e-6,
             reflection=None, deposit=None):
    """Every seed of one (dx, D): a list of dicts (column_stats + tracer tallies)."""
    run = build_pit(dx, depth, radius, work, n_rays, shape, rounding, deposit)
    rows = []
    for s in seeds:
        ex = CountingExchange(run, s, reflection)
        rec = run._begin_window(ex, 0.0)
        tr = ex.trace_result
        row = column_stats(run, radius)
        # the reconstructed surface's own power on the bottom footprint, before the deposit
        from protocol.stl import decode_stl
        from sph_server.heat.heat_sources import triangle_centroids_areas

        stl = (run.out / "surfaces" / "surface_0000.stl").read_bytes()
        tri = decode_stl(stl).astype(np.float64)
        cent, areas = triangle_centroids_areas(tri)
        pw = np.asarray(ex.inner.results[-1].intensity, dtype=np.float64) * areas
        sq = (np.abs(cent[:, 0]) < dx) & (np.abs(cent[:, 1]) < dx)
        row["foot_tri_Wm2"] = float(pw[sq].sum() / _projected_area(tri[sq]))
        row.update({"seed": int(s), "dx_m": dx, "depth_m": depth, "absorbed_W": rec["absorbed_W"],
                    "incident_W": rec["incident_W"], "triangles": rec["triangles"],
                    "surface_particles": rec["surface_particles"],
                    "refl_per_ray": float(tr.n_hits) / float(tr.n_rays) - 1.0,
                    "z0_m": run.path.z0})
        rows.append(row)
    return rows, run


def _projected_area(tri):
    """Σ over triangles (m, 3, 3) of their area projected on the x-y plane, m²."""
    e1, e2 = tri[:, 1, :2] - tri[:, 0, :2], tri[:, 2, :2] - tri[:, 0, :2]
    return float(0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum())


def paraboloid_mesh(z0, depth, radius, r_out, n_r=160, n_out=40, n_theta=192, shape="paraboloid",
                    rounding=50e-6):
    """Triangles (m, 3, 3) m of z = z0 − d(r) (:func:`pit_depth`) for r < R and z = z0 for
    R ≤ r ≤ r_out (a polar grid, rings at r_k, n_theta sectors; the centre a fan)."""
    r_in = np.linspace(0.0, radius, n_r + 1) if depth > 0 else np.linspace(0.0, radius, n_r // 4 + 1)
    r = np.r_[r_in, np.linspace(radius, r_out, n_out + 1)[1:]]
    z = z0 - pit_depth(r, depth, radius, shape, rounding)
    th = np.linspace(0.0, 2 * math.pi, n_theta + 1)
    c, s = np.cos(th), np.sin(th)
    P = np.stack([r[:, None] * c[None, :], r[:, None] * s[None, :],
                  np.broadcast_to(z[:, None], (r.size, th.size))], axis=-1)   # (nr, nθ+1, 3)
    tris = []
    # centre fan
    for j in range(n_theta):
        tris.append([P[0, 0], P[1, j], P[1, j + 1]])
    a, b = P[1:-1, :-1], P[1:-1, 1:]
    cc, d = P[2:, :-1], P[2:, 1:]
    t1 = np.stack([a, cc, d], axis=-2).reshape(-1, 3, 3)
    t2 = np.stack([a, d, b], axis=-2).reshape(-1, 3, 3)
    return np.concatenate([np.array(tris), t1, t2]).astype(np.float64)


def reference(run, depth, radius, dxs, seeds, shape="paraboloid", rounding=50e-6,
              reflection=None):
    """The exact cavity traced like the particles' surface: per seed, absorbed W and the
    projected absorbed power density on |x|,|y| < dx (per dx of ``dxs``) and on r < R/2."""
    from protocol.stl import encode_stl
    from sph_server.heat.heat_sources import triangle_centroids_areas

    tri = paraboloid_mesh(run.path.z0, depth, radius, run.path.roi, shape=shape,
                          rounding=rounding)
    stl = encode_stl(tri)
    cent, areas = triangle_centroids_areas(tri)
    beam = run.beam_at(0.0)
    out = []
    for s in seeds:
        ex = CountingExchange(run, s, reflection)
        res = ex.exchange(0, 0.0, stl, np.full(len(tri), 300.0), beam)
        pw = np.asarray(res.intensity, dtype=np.float64) * areas
        r = np.hypot(cent[:, 0], cent[:, 1])
        row = {"seed": int(s), "absorbed_W": float(res.absorbed_W),
               "half_Wm2": float(pw[r < 0.5 * radius].sum() / (math.pi * (0.5 * radius) ** 2)),
               "refl_per_ray": float(ex.trace_result.n_hits) / float(ex.trace_result.n_rays) - 1.0}
        for dx in dxs:
            sq = (np.abs(cent[:, 0]) < dx) & (np.abs(cent[:, 1]) < dx)
            row[f"foot{dx * 1e6:.0f}_Wm2"] = float(pw[sq].sum() / _projected_area(tri[sq]))
        out.append(row)
    return out


def _ms(vals):
    v = np.asarray(vals, dtype=np.float64)
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dx", type=float, nargs="+", default=[50.0, 35.0, 25.0], help="µm")
    ap.add_argument("--depth", type=float, nargs="+", default=[0.0, 150.0, 300.0], help="µm")
    ap.add_argument("--radius", type=float, default=150.0, help="mouth radius R, µm")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--shape", choices=["paraboloid", "cone"], default="paraboloid")
    ap.add_argument("--rounding", type=float, default=50.0, help="cone: tip sphere radius, µm")
    ap.add_argument("--reflection", choices=["specular", "lambert"], default=None,
                    help="override the tracer's reflection (default: the scene's, specular)")
    ap.add_argument("--deposit", choices=["sources", "vertices"], default=None,
                    help="coupling.deposit (default: the scene's, sources)")
    ap.add_argument("--rays", type=int, default=None, help="laser.n_rays (default: the scene's)")
    ap.add_argument("--work", default=None, help="folder for the runs (default: a temp dir)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    work = Path(a.work) if a.work else Path(tempfile.mkdtemp(prefix="pit_deposit_"))
    R = a.radius * 1e-6
    dxs = [d * 1e-6 for d in a.dx]
    result = {"cases": [], "reference": []}
    print("dx[um] D[um] absorbed[W] deposited[W] P_bot/dx2 col_bot/dx2 top<R/2 col<R/2 "
          "[GW/m2]  refl/ray  z_bot-z0[um] surf tri")
    for D in [d * 1e-6 for d in a.depth]:
        run = None
        for dx in dxs:
            rows, run = run_case(dx, D, R, a.seeds, work, a.rays, a.shape, a.rounding * 1e-6,
                                 a.reflection, a.deposit)
            result["cases"].extend(rows)
            f = {k: _ms([r[k] for r in rows]) for k in
                 ("absorbed_W", "deposited_W", "P_bot_Wm2", "col_bot_Wm2", "top_half_Wm2",
                  "col_half_Wm2", "refl_per_ray", "foot_tri_Wm2")}
            print(f"{dx * 1e6:5.0f} {D * 1e6:5.0f} {f['absorbed_W'][0]:7.1f}±{f['absorbed_W'][1]:4.1f} "
                  f"{f['deposited_W'][0]:7.1f} "
                  + " ".join(f"{f[k][0] / 1e9:6.2f}±{f[k][1] / 1e9:4.2f}" for k in
                             ("P_bot_Wm2", "col_bot_Wm2", "top_half_Wm2", "col_half_Wm2"))
                  + f" {f['refl_per_ray'][0]:5.3f} {(rows[0]['z_bot_m'] - rows[0]['z0_m']) * 1e6:7.1f}"
                  f" {rows[0]['surface_particles']} {rows[0]['triangles']}"
                  f"  mesh on footprint {f['foot_tri_Wm2'][0] / 1e9:.2f}±{f['foot_tri_Wm2'][1] / 1e9:.2f}",
                  flush=True)
        ref = reference(run, D, R, dxs, a.seeds, a.shape, a.rounding * 1e-6, a.reflection)
        for r in ref:
            r["depth_m"] = D
        result["reference"].extend(ref)
        f = {k: _ms([r[k] for r in ref]) for k in ref[0] if k not in ("seed", "depth_m")}
        print(f"  ref D={D * 1e6:.0f}: absorbed {f['absorbed_W'][0]:.1f}±{f['absorbed_W'][1]:.1f} W, "
              f"r<R/2 {f['half_Wm2'][0] / 1e9:.2f}±{f['half_Wm2'][1] / 1e9:.2f} GW/m2, "
              + ", ".join(f"|x|,|y|<{dx * 1e6:.0f}um {f[f'foot{dx * 1e6:.0f}_Wm2'][0] / 1e9:.2f}"
                          f"±{f[f'foot{dx * 1e6:.0f}_Wm2'][1] / 1e9:.2f}" for dx in dxs)
              + f", refl/ray {f['refl_per_ray'][0]:.3f}", flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
