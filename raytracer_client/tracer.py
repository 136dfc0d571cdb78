"""Monte-Carlo tracing of a laser beam through multiple reflections on a triangle mesh.

Algorithm (paper §3; ``../shared/DESIGN.md``, "Standalone ray tracing"):

1. Sample N rays of power P/N each from the beam profile (``beam.py``), starting before the mesh.
2. Intersect all live rays with the mesh in one call (Embree through embreex, float32; or
   a brute-force float64 numpy engine as the slow reference).
3. At a hit on triangle j with angle of incidence θ: the ray of power w deposits w·A(θ, T_j)
   on triangle j and keeps w·(1 − A); it is reflected specularly, d' = d − 2(d·n)n, or
   diffusely (Lambert, cosine-weighted about the normal on the incident side: cos θ' = √u₁,
   φ = 2πu₂, physics_data.md §2.3). The side a ray hits is the side it hits: the normal used
   is the one facing the incoming ray, never an assumed outward normal.
4. Repeat until the ray leaves (no hit → *escaped*), its power drops below
   ``min_power_fraction`` × its initial power (the rest is booked *lost*, exact booking, no
   roulette), or it has been reflected ``max_reflections`` times. The power left after the
   last allowed reflection is traced once more without absorption: if it leaves it is
   *escaped*, if it hits the mesh again it is *lost* (trapped).

Every watt is booked: incident = absorbed + escaped + lost (to rounding, ~1e-15 relative).
Per-triangle intensity = absorbed power / area; triangles of zero area (area ≤ 1e-14 × extent²)
are left out of the scene, get no power and are counted in ``n_zero_area``.

Float32: the mesh is shifted to its bounding-box centre and scaled by its extent before it
goes to Embree; hit points are rebuilt in float64 from Embree's barycentric (u, v) on the
float64 triangle, and reflected rays start ``offset_rel`` × extent off the surface along the
normal on the incident side, so they do not re-hit their own triangle (``n_self_hits``
counts any that would, and must be 0).
"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numba import njit

from .beam import SAMPLINGS, Beam
from .optics import MODE_CONSTANT, MODE_FRESNEL_MEAN, MODE_FRESNEL_P, MODE_FRESNEL_S

REFLECTIONS = ("specular", "lambert")
ENGINES = ("embree", "numpy")

#: A triangle with area <= ZERO_AREA_REL * extent² is degenerate (zero area).
ZERO_AREA_REL = 1e-14
#: Reflected rays start this fraction of the mesh extent off the surface (float32 Embree).
OFFSET_REL = 2e-6  # about 64 float32 ulps of the scaled (|x| <= 0.5) coordinates

# Indices into the kernel's ``stats`` (float64) accumulator: Kahan sum and compensation.
_ESC, _ESC_C, _CUT, _CUT_C, _MAX, _MAX_C = range(6)
# Indices into the kernel's ``counts`` (int64) accumulator.
_HITS, _SELF = range(2)


@dataclass(frozen=True)
class TraceResult:
    """Tallies of one trace (all powers in W).

    intensity : (n,) float64, W/m², absorbed power / triangle area (0 on zero-area triangles).
    absorbed_per_triangle : (n,) float64, W.
    incident_W, absorbed_W, escaped_W, lost_W : float, W; lost = lost_cutoff + lost_trapped.
    lost_cutoff_W : power of rays ended by the ``min_power_fraction`` cut-off.
    lost_trapped_W : power still hitting the mesh after ``max_reflections`` reflections.
    n_rays : rays launched. n_zero_area : triangles of zero area (given no power).
    n_segments : ray segments cast into the intersector (all bounces). n_hits : segments that
    hit. n_self_hits : hits on the triangle the ray just left (numerical, must be 0).
    n_bounces : intersector calls. wall_time_s : s. engine_time_s : s spent in the intersector.
    """

    intensity: np.ndarray
    absorbed_per_triangle: np.ndarray
    incident_W: float
    absorbed_W: float
    escaped_W: float
    lost_W: float
    lost_cutoff_W: float
    lost_trapped_W: float
    n_rays: int
    n_zero_area: int
    n_segments: int
    n_hits: int
    n_self_hits: int
    n_bounces: int
    wall_time_s: float
    engine_time_s: float

    @property
    def absorptance(self) -> float:
        """absorbed_W / incident_W (0 when nothing is incident)."""
        return self.absorbed_W / self.incident_W if self.incident_W > 0.0 else 0.0

    @property
    def balance_residual(self) -> float:
        """|incident − absorbed − escaped − lost| / incident (0 when nothing is incident)."""
        if self.incident_W == 0.0:
            return abs(self.absorbed_W + self.escaped_W + self.lost_W)
        return abs(self.incident_W - self.absorbed_W - self.escaped_W - self.lost_W) / self.incident_W

    def summary(self) -> dict:
        """The scalar fields as a JSON-ready dict (DESIGN.md result.json keys first)."""
        return {
            "incident_W": self.incident_W,
            "absorbed_W": self.absorbed_W,
            "escaped_W": self.escaped_W,
            "lost_W": self.lost_W,
            "absorptance": self.absorptance,
            "n_rays": self.n_rays,
            "wall_time_s": self.wall_time_s,
            "lost_cutoff_W": self.lost_cutoff_W,
            "lost_trapped_W": self.lost_trapped_W,
            "n_zero_area": self.n_zero_area,
            "n_segments": self.n_segments,
            "n_hits": self.n_hits,
            "n_self_hits": self.n_self_hits,
            "n_bounces": self.n_bounces,
            "engine_time_s": self.engine_time_s,
        }


# ---------------------------------------------------------------------------------------------
# numba kernels
# ---------------------------------------------------------------------------------------------
@njit(cache=True)
def _kahan_add(acc, i, value):
    """acc[i] += value with Kahan compensation kept in acc[i + 1]."""
    y = value - acc[i + 1]
    t = acc[i] + y
    acc[i + 1] = (t - acc[i]) - y
    acc[i] = t


@njit(cache=True)
def fresnel_absorptance_scalar(N, mu, mode):
    """Exact Fresnel absorptance for one hit (physics_data.md §2.2, Born & Wolf §14.4.1).

    N : complex128, n + ik. mu : float64, cos θ in [0, 1]. mode : MODE_FRESNEL_MEAN (mean of s
    and p: unpolarised / circular), MODE_FRESNEL_S or MODE_FRESNEL_P. Returns A in [0, 1].
    r_s = (μ − √(N² − sin²θ)) / (μ + √(N² − sin²θ)), r_p = (N²μ − √·) / (N²μ + √·), A = 1 − |r|².
    """
    sin2 = 1.0 - mu * mu
    N2 = N * N
    root = np.sqrt(N2 - sin2)  # principal branch
    rs = (mu - root) / (mu + root)
    rp = (N2 * mu - root) / (N2 * mu + root)
    a_s = 1.0 - (rs.real * rs.real + rs.imag * rs.imag)
    a_p = 1.0 - (rp.real * rp.real + rp.imag * rp.imag)
    if mode == MODE_FRESNEL_S:
        return a_s
    if mode == MODE_FRESNEL_P:
        return a_p
    return 0.5 * (a_s + a_p)


@njit(cache=True)
def _bounce_kernel(o, d, w, prev, prim_raw, uu, vv, prim_map, tri, normal, index_N, mode,
                   A_const, lambert, rand, offset, w_cut, absorb, centre, inv_scale,
                   absorbed_tri, stats, counts, o_out, d_out, w_out, prev_out, o32_out,
                   d32_out):
    """Process one intersector answer for m live rays; write the surviving rays compacted.

    Inputs: o, d (m, 3) float64 (m, unit); w (m,) float64 W; prev (m,) int64 last triangle
    (−1 none); prim_raw (m,) int32 scene primitive (−1 miss); uu, vv (m,) float64 barycentric
    (hit = (1−u−v) v0 + u v1 + v v2); prim_map (n_live_tri,) int64 scene → mesh index;
    tri (n, 3, 3) float64 m; normal (n, 3) float64 unit; index_N (n,) complex128; mode int;
    A_const float; lambert bool; rand (m, 2) float64 uniform (Lambert); offset float m;
    w_cut float W; absorb bool (False: final classification pass, hits are lost);
    centre (3,) float64 m, inv_scale float 1/m for the float32 copies.
    Accumulated: absorbed_tri (n,) W; stats (6,) Kahan sums of escaped / cut / trapped W;
    counts (2,) hits and self-hits. Outputs (first k rows): o_out, d_out, w_out, prev_out,
    o32_out, d32_out (float32, scaled). Returns k.
    """
    m = o.shape[0]
    k = 0
    for i in range(m):
        p = prim_raw[i]
        if p < 0:
            _kahan_add(stats, _ESC, w[i])
            continue
        j = prim_map[p]
        counts[_HITS] += 1
        if j == prev[i]:
            counts[_SELF] += 1
        if not absorb:
            _kahan_add(stats, _MAX, w[i])
            continue
        dx, dy, dz = d[i, 0], d[i, 1], d[i, 2]
        nx, ny, nz = normal[j, 0], normal[j, 1], normal[j, 2]
        dn = dx * nx + dy * ny + dz * nz
        if dn > 0.0:  # normal on the incident side
            nx, ny, nz = -nx, -ny, -nz
            dn = -dn
        mu = min(-dn, 1.0)
        if mode == MODE_CONSTANT:
            a = A_const
        else:
            a = fresnel_absorptance_scalar(index_N[j], mu, mode)
        dep = w[i] * a
        absorbed_tri[j] += dep
        w_new = w[i] - dep
        if w_new < w_cut:
            _kahan_add(stats, _CUT, w_new)
            continue
        u = uu[i]
        v = vv[i]
        b0 = 1.0 - u - v
        px = b0 * tri[j, 0, 0] + u * tri[j, 1, 0] + v * tri[j, 2, 0] + offset * nx
        py = b0 * tri[j, 0, 1] + u * tri[j, 1, 1] + v * tri[j, 2, 1] + offset * ny
        pz = b0 * tri[j, 0, 2] + u * tri[j, 1, 2] + v * tri[j, 2, 2] + offset * nz
        if lambert:
            # orthonormal basis about n (Duff et al., JCGT 6(1) 2017)
            sgn = 1.0 if nz >= 0.0 else -1.0
            aa = -1.0 / (sgn + nz)
            bb = nx * ny * aa
            t1x, t1y, t1z = 1.0 + sgn * nx * nx * aa, sgn * bb, -sgn * nx
            t2x, t2y, t2z = bb, sgn + ny * ny * aa, -ny
            ct = math.sqrt(rand[i, 0])
            st = math.sqrt(max(0.0, 1.0 - rand[i, 0]))
            phi = 2.0 * math.pi * rand[i, 1]
            cp = math.cos(phi) * st
            sp = math.sin(phi) * st
            rx = ct * nx + cp * t1x + sp * t2x
            ry = ct * ny + cp * t1y + sp * t2y
            rz = ct * nz + cp * t1z + sp * t2z
        else:
            rx = dx - 2.0 * dn * nx
            ry = dy - 2.0 * dn * ny
            rz = dz - 2.0 * dn * nz
        inv = 1.0 / math.sqrt(rx * rx + ry * ry + rz * rz)
        rx *= inv
        ry *= inv
        rz *= inv
        o_out[k, 0] = px
        o_out[k, 1] = py
        o_out[k, 2] = pz
        d_out[k, 0] = rx
        d_out[k, 1] = ry
        d_out[k, 2] = rz
        w_out[k] = w_new
        prev_out[k] = j
        o32_out[k, 0] = (px - centre[0]) * inv_scale
        o32_out[k, 1] = (py - centre[1]) * inv_scale
        o32_out[k, 2] = (pz - centre[2]) * inv_scale
        d32_out[k, 0] = rx
        d32_out[k, 1] = ry
        d32_out[k, 2] = rz
        k += 1
    return k


# ---------------------------------------------------------------------------------------------
# intersection engines
# ---------------------------------------------------------------------------------------------
class _EmbreeEngine:
    """Embree (embreex) on the shifted and scaled float32 mesh, rays split over threads."""

    def __init__(self, tri_scaled32: np.ndarray, n_threads: int):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.scene = rtcore_scene.EmbreeScene()
        TriangleMesh(self.scene, np.ascontiguousarray(tri_scaled32, dtype=np.float32))
        self.n_threads = max(1, int(n_threads))
        self.pool = ThreadPoolExecutor(self.n_threads) if self.n_threads > 1 else None

    def _run(self, o32, d32):
        res = self.scene.run(o32, d32, output=1)
        return res["primID"], res["u"], res["v"]

    def intersect(self, o64, d64, o32, d32):
        """prim (m,) int32 (−1 miss), u, v (m,) float64 barycentric of the first hit."""
        m = o32.shape[0]
        if self.pool is None or m < 20_000:
            p, u, v = self._run(o32, d32)
        else:
            bounds = np.linspace(0, m, self.n_threads + 1).astype(np.int64)
            parts = list(self.pool.map(lambda ab: self._run(o32[ab[0]:ab[1]], d32[ab[0]:ab[1]]),
                                       zip(bounds[:-1], bounds[1:])))
            p = np.concatenate([q[0] for q in parts])
            u = np.concatenate([q[1] for q in parts])
            v = np.concatenate([q[2] for q in parts])
        return p, u.astype(np.float64), v.astype(np.float64)

    def close(self):
        if self.pool is not None:
            self.pool.shutdown()


class _NumpyEngine:
    """Brute-force Möller–Trumbore in float64 numpy: the slow, independent reference for tests.

    Every ray is tested against every triangle (chunked), keeping the nearest hit with t > 0
    (Möller & Trumbore, J. Graphics Tools 2(1) 1997). trimesh's numpy engine would need the
    ``rtree`` package, which keyhole does not depend on; this reference has no dependency and
    shares nothing with Embree.
    """

    def __init__(self, tri64: np.ndarray, chunk_pairs: int = 4_000_000):
        self.v0 = tri64[:, 0]
        self.e1 = tri64[:, 1] - tri64[:, 0]
        self.e2 = tri64[:, 2] - tri64[:, 0]
        self.chunk = max(1, chunk_pairs // max(1, len(tri64)))

    def intersect(self, o64, d64, o32, d32):
        m = o64.shape[0]
        prim = np.full(m, -1, dtype=np.int32)
        u_out = np.zeros(m)
        v_out = np.zeros(m)
        for a in range(0, m, self.chunk):
            o = o64[a:a + self.chunk, None, :]
            d = d64[a:a + self.chunk, None, :]
            pvec = np.cross(d, self.e2[None])
            det = np.einsum("rtk,tk->rt", pvec, self.e1)
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / det
                tvec = o - self.v0[None]
                u = np.einsum("rtk,rtk->rt", tvec, pvec) * inv
                qvec = np.cross(tvec, self.e1[None])
                v = np.einsum("rtk,rtk->rt", d, qvec) * inv
                t = np.einsum("rtk,tk->rt", qvec, self.e2) * inv
            ok = (det != 0.0) & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0) & (t > 0.0)
            t = np.where(ok, t, np.inf)
            best = np.argmin(t, axis=1)
            rows = np.arange(t.shape[0])
            hit = np.isfinite(t[rows, best])
            sl = slice(a, a + t.shape[0])
            prim[sl] = np.where(hit, best, -1)
            u_out[sl] = np.where(hit, u[rows, best], 0.0)
            v_out[sl] = np.where(hit, v[rows, best], 0.0)
        return prim, u_out, v_out

    def close(self):
        pass


# ---------------------------------------------------------------------------------------------
# public entry
# ---------------------------------------------------------------------------------------------
def _check_mesh(triangles, temperature):
    tri = np.asarray(triangles, dtype=np.float64)
    if tri.size == 0:
        tri = tri.reshape(0, 3, 3)
    if tri.ndim != 3 or tri.shape[1:] != (3, 3):
        raise ValueError(f"triangles must have shape (n, 3, 3), got {tri.shape}")
    bad = ~np.isfinite(tri).all(axis=(1, 2))
    if bad.any():
        idx = np.flatnonzero(bad)
        raise ValueError(f"triangles contain non-finite coordinates: triangle index {idx[0]}"
                         f" ({idx.size} bad triangle(s), first {idx[:10].tolist()})")
    temp = np.asarray(temperature, dtype=np.float64)
    if temp.ndim == 0:
        temp = np.full(tri.shape[0], float(temp))
    if temp.shape != (tri.shape[0],):
        raise ValueError(f"temperature must have shape ({tri.shape[0]},), one per triangle,"
                         f" got {temp.shape}")
    badt = ~np.isfinite(temp)
    if badt.any():
        raise ValueError(f"temperature is not finite at triangle index {np.flatnonzero(badt)[0]}")
    return np.ascontiguousarray(tri), temp


def triangle_areas_normals(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Areas (n,) float64 m² and unit normals (n, 3) float64 (right-hand rule; 0 if degenerate).

    tri : (n, 3, 3) float64, m. area = |(v1 − v0) × (v2 − v0)| / 2.
    """
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(cross, axis=1)
    normal = np.zeros_like(cross)
    ok = length > 0.0
    normal[ok] = cross[ok] / length[ok, None]
    return 0.5 * length, normal


def trace(triangles, temperature, beam: Beam, optics, *, n_rays: int, max_reflections: int = 50,
          seed: int = 0, reflection: str = "specular", sampling: str = "random",
          engine: str = "embree", min_power_fraction: float = 1e-6,
          n_threads: int | None = None, _ray_log: list | None = None) -> TraceResult:
    """Trace ``beam`` on a triangle mesh and tally the absorbed power per triangle.

    Parameters
    ----------
    triangles : (n, 3, 3) float64, m. Vertex coordinates, in the order of the result arrays.
    temperature : (n,) float64, K (or a scalar for every triangle).
    beam : Beam.
    optics : OpticsTable or ConstantAbsorptivity (anything with ``kernel_arrays(T)``).
    n_rays : int ≥ 1 (when the power is > 0). Rays launched, P/n_rays each.
    max_reflections : int ≥ 0. Reflections followed per ray (module docstring, step 4).
    seed : int. Seeds the beam sampling and the Lambert directions; the same seed gives the
        same result whatever ``n_threads``.
    reflection : ``"specular"`` or ``"lambert"``.
    sampling : ``"random"`` (PCG64) or ``"sobol"`` (scrambled Sobol) for the beam's rays.
    engine : ``"embree"`` (the engine) or ``"numpy"`` (brute-force float64, slow reference).
    min_power_fraction : float in [0, 1). A ray below this fraction of its initial power ends
        and its remaining power is booked lost.
    n_threads : threads for Embree (default: the CPUs available to this process).

    Returns
    -------
    TraceResult. Raises ValueError naming the offending input (non-finite triangle index, bad
    shape, unknown option).
    """
    t_start = time.perf_counter()
    tri, temp = _check_mesh(triangles, temperature)
    if reflection not in REFLECTIONS:
        raise ValueError(f"reflection must be one of {REFLECTIONS}, got {reflection!r}")
    if sampling not in SAMPLINGS:
        raise ValueError(f"sampling must be one of {SAMPLINGS}, got {sampling!r}")
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    if int(max_reflections) != max_reflections or max_reflections < 0:
        raise ValueError(f"max_reflections must be an integer >= 0, got {max_reflections!r}")
    if not 0.0 <= float(min_power_fraction) < 1.0:
        raise ValueError(f"min_power_fraction must be in [0, 1), got {min_power_fraction!r}")
    n_rays = int(n_rays)
    power = float(beam.power_W)
    if n_rays < 0 or (n_rays == 0 and power > 0.0):
        raise ValueError(f"n_rays must be >= 1 for a beam with power, got {n_rays}")
    if n_threads is None:
        n_threads = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()

    n_tri = tri.shape[0]
    area, normal = triangle_areas_normals(tri)
    extent = float(np.ptp(tri.reshape(-1, 3), axis=0).max()) if n_tri else 0.0
    zero = area <= ZERO_AREA_REL * extent * extent
    prim_map = np.flatnonzero(~zero).astype(np.int64)
    mode, index_N, A_const = optics.kernel_arrays(temp)

    absorbed_tri = np.zeros(n_tri)
    stats = np.zeros(6)
    counts = np.zeros(2, dtype=np.int64)
    n_segments = 0
    n_bounces = 0
    engine_time = 0.0

    if power > 0.0 and prim_map.size == 0:
        _kahan_add(stats, _ESC, power)  # nothing to hit: every ray leaves
    elif power > 0.0:
        centre = 0.5 * (tri.reshape(-1, 3).min(axis=0) + tri.reshape(-1, 3).max(axis=0))
        inv_scale = 1.0 / extent
        offset = OFFSET_REL * extent
        if engine == "embree":
            scaled = ((tri[prim_map] - centre) * inv_scale).astype(np.float32)
            eng = _EmbreeEngine(scaled, n_threads)
        else:
            eng = _NumpyEngine(tri[prim_map])
        try:
            o, d = beam.sample(n_rays, seed=seed, sampling=sampling,
                               start_offset=beam.start_offset_before(tri))
            w = np.full(n_rays, power / n_rays)
            prev = np.full(n_rays, -1, dtype=np.int64)
            o32 = ((o - centre) * inv_scale).astype(np.float32)
            d32 = d.astype(np.float32)
            bufs = (np.empty_like(o), np.empty_like(d), np.empty_like(w), np.empty_like(prev),
                    np.empty_like(o32), np.empty_like(d32))
            rng = np.random.Generator(np.random.PCG64([seed, 1]))
            no_rand = np.zeros((0, 2))
            w_cut = float(min_power_fraction) * power / n_rays
            m = n_rays
            for bounce in range(int(max_reflections) + 2):
                if m == 0:
                    break
                absorb = bounce <= max_reflections
                t0 = time.perf_counter()
                prim, u, v = eng.intersect(o[:m], d[:m], o32[:m], d32[:m])
                engine_time += time.perf_counter() - t0
                if _ray_log is not None:
                    _ray_log.append((o32[:m].copy(), d32[:m].copy()))
                n_segments += m
                n_bounces += 1
                lambert = reflection == "lambert" and absorb
                rand = rng.random((m, 2)) if lambert else no_rand
                m = _bounce_kernel(o[:m], d[:m], w[:m], prev[:m], prim, u, v, prim_map, tri, normal, index_N,
                                   mode, A_const, lambert, rand, offset, w_cut, absorb, centre,
                                   inv_scale, absorbed_tri, stats, counts, *bufs)
                new = bufs
                bufs = (o, d, w, prev, o32, d32)
                o, d, w, prev, o32, d32 = new
        finally:
            eng.close()

    intensity = np.zeros(n_tri)
    intensity[~zero] = absorbed_tri[~zero] / area[~zero]
    lost_cut = float(stats[_CUT])
    lost_trapped = float(stats[_MAX])
    return TraceResult(
        intensity=intensity,
        absorbed_per_triangle=absorbed_tri,
        incident_W=power,
        absorbed_W=float(math.fsum(absorbed_tri)),
        escaped_W=float(stats[_ESC]),
        lost_W=lost_cut + lost_trapped,
        lost_cutoff_W=lost_cut,
        lost_trapped_W=lost_trapped,
        n_rays=n_rays,
        n_zero_area=int(zero.sum()),
        n_segments=int(n_segments),
        n_hits=int(counts[_HITS]),
        n_self_hits=int(counts[_SELF]),
        n_bounces=n_bounces,
        wall_time_s=time.perf_counter() - t_start,
        engine_time_s=engine_time,
    )
