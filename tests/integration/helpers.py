"""Process helpers for integration tests: every spawned process is killed in a finally."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from protocol.stl import encode_stl

ENV = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1")


def crater_mesh(depth, radius=4e-4, n=24):
    """A paraboloid crater z = -depth (1 - r²/R²) on a square plate, as triangles (m,3,3)."""
    g = np.linspace(-2 * radius, 2 * radius, n)
    X, Y = np.meshgrid(g, g)
    R2 = (X**2 + Y**2) / radius**2
    Z = np.where(R2 < 1, -depth * (1 - R2), 0.0)
    tris = []
    for i in range(n - 1):
        for j in range(n - 1):
            p = lambda a, b: (X[a, b], Y[a, b], Z[a, b])
            tris.append([p(i, j), p(i + 1, j), p(i + 1, j + 1)])
            tris.append([p(i, j), p(i + 1, j + 1), p(i, j + 1)])
    return np.array(tris)


def make_replay_dir(path: Path, n_steps=4, n_rays=20000):
    path.mkdir(parents=True, exist_ok=True)
    for k in range(n_steps):
        tri = crater_mesh(depth=1e-4 * (k + 1))
        (path / f"surface_{k:04d}.stl").write_bytes(encode_stl(tri))
        np.save(path / f"temperature_{k:04d}.npy", np.linspace(300, 3000, len(tri)).astype(np.float32))
    meta = {"welcome": {"scene": "replay-test", "material": "iron",
                        "optics": {"kind": "table", "name": "iron"}, "beam": {},
                        "tracer": {"n_rays": n_rays, "seed": 3, "max_reflections": 20}},
            "beam": {"position": [0.0, 0.0, 1e-3], "power_W": 3000.0, "spot_diameter_m": 3e-4},
            "steps": [{"t": 1e-4 * k} for k in range(n_steps)]}
    (path / "replay.json").write_text(json.dumps(meta))
    return path


def start_server(args, **kw):
    proc = subprocess.Popen([sys.executable, "-m", "sph_server", *args, "--bind", "tcp://127.0.0.1:0",
                             "--announce"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=ENV, **kw)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError("server exited before listening: " + proc.stderr.read())
        ev = json.loads(line)
        if ev["event"] == "listening":
            return proc, ev["address"]
    raise RuntimeError("server did not announce its address")


def start_client(address, *extra):
    return subprocess.Popen([sys.executable, "-m", "raytracer_client", "--connect", address, *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)


def kill_all(*procs):
    for p in procs:
        if p is not None and p.poll() is None:
            p.kill()
            p.wait(10)
