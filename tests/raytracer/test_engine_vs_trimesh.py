"""The tracer's Embree engine against trimesh's pure-numpy ray engine on the same rays."""

import numpy as np
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector

from raytracer_client.tracer import _EmbreeEngine


def test_first_hits_agree_with_trimesh_numpy_engine():
    # a keyhole-like open cone (radius 1, depth 4) as triangles, and rays from above
    n = 64
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rim = np.c_[np.cos(ang), np.sin(ang), np.zeros(n)]
    tip = np.array([0.0, 0.0, -4.0])
    tri = np.array([[rim[i], rim[(i + 1) % n], tip] for i in range(n)])
    mesh = trimesh.Trimesh(vertices=tri.reshape(-1, 3), faces=np.arange(3 * n).reshape(-1, 3), process=False)
    rng = np.random.default_rng(4)
    m = 4000
    r = 0.95 * np.sqrt(rng.random(m))
    phi = 2 * np.pi * rng.random(m)
    o = np.c_[r * np.cos(phi), r * np.sin(phi), np.ones(m)]
    d = np.c_[0.3 * rng.normal(size=(m, 2)), -np.ones(m)]
    d /= np.linalg.norm(d, axis=1)[:, None]
    ref = RayMeshIntersector(mesh).intersects_first(o, d)
    eng = _EmbreeEngine(tri.astype(np.float32))
    prim, _, _ = eng.intersect(o, d, o.astype(np.float32), d.astype(np.float32))
    agree = np.mean(prim == ref)
    assert (ref >= 0).mean() > 0.5  # most rays hit the cone
    assert agree > 0.995, agree  # differences only on shared edges, in float32
