"""``raytracer-client trace``: trace one STL mesh without a server (DESIGN.md contract).

    raytracer-client trace MESH.stl --power W --spot-diameter M [--profile gaussian|tophat]
        [--optics FILE.csv | --absorptivity A] [--temperature K] [--reflection specular|lambert]
        [--rays N] [--max-reflections K] [--seed S] [--sampling random|sobol] --out DIR

Writes ``DIR/result.json`` (incident_W, absorbed_W, escaped_W, lost_W, absorptance, n_rays,
wall_time_s, and further diagnostics) and ``DIR/intensity.npy`` ((n,) float64, W/m², in the
STL's triangle order). Further options: ``--position X Y Z``, ``--direction X Y Z``,
``--waist-z Z``, ``--m2``, ``--wavelength``, ``--polarisation``, ``--threads``.

``trace_command(argv)`` is what ``raytracer_client.cli`` calls with the arguments after the
word ``trace``; ``python -m raytracer_client.trace_cli ...`` runs it directly.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from .beam import PROFILES, SAMPLINGS, Beam
from .optics import POLARISATIONS, ConstantAbsorptivity, OpticsTable
from .tracer import REFLECTIONS, trace

_HEADER = 80
_RECORD = 50


def read_stl(path) -> np.ndarray:
    """Triangles of a binary or ASCII STL file, (n, 3, 3) float64, m, in file order.

    Binary STL goes through ``protocol.stl.decode_stl`` (the project's codec). A file that is
    not valid binary STL but starts with ``solid`` is read as ASCII by trimesh with
    ``process=False`` (no merging, no dropping of degenerate triangles). Raises ValueError
    naming the file on anything else.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ValueError(f"cannot read mesh {path}: {err.strerror}") from None
    binary_error = None
    try:
        return _decode_binary(data).astype(np.float64)
    except ValueError as err:
        binary_error = err
    if data.lstrip()[:5].lower() == b"solid":
        import trimesh

        try:
            mesh = trimesh.load(str(path), file_type="stl", process=False)
        except Exception as err:  # trimesh raises various types on bad ASCII
            raise ValueError(f"{path}: not a readable ASCII STL: {err}") from None
        return np.asarray(mesh.triangles, dtype=np.float64).reshape(-1, 3, 3)
    raise ValueError(f"{path}: not a binary STL ({binary_error}) and not ASCII ('solid ...')")


def _decode_binary(data: bytes) -> np.ndarray:
    try:
        from protocol.stl import decode_stl
    except ImportError:  # codec not available: minimal local reader with the same checks
        decode_stl = None
    if decode_stl is not None:
        return decode_stl(data, max_triangles=50_000_000)
    if len(data) < _HEADER + 4:
        raise ValueError(f"binary STL is {len(data)} bytes, shorter than its 84-byte header")
    n = int(np.frombuffer(data, "<u4", 1, _HEADER)[0])
    if len(data) != _HEADER + 4 + _RECORD * n:
        raise ValueError(f"binary STL declares {n} triangles but has {len(data)} bytes")
    rec = np.frombuffer(data, np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]),
                        n, _HEADER + 4)
    return np.array(rec["v"])


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="raytracer-client trace",
                                description="Trace a laser beam on one STL mesh (no server).")
    p.add_argument("mesh", help="binary or ASCII STL, m")
    p.add_argument("--power", type=float, required=True, help="beam power, W")
    p.add_argument("--spot-diameter", type=float, required=True,
                   help="m; gaussian: 2w (1/e² radius w); tophat: full disk diameter")
    p.add_argument("--profile", choices=PROFILES, default="gaussian")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--optics", help="CSV with header temperature_K,n,k (default: iron table)")
    g.add_argument("--absorptivity", type=float, help="constant absorptance A in [0, 1]")
    p.add_argument("--temperature", type=float, default=300.0, help="every triangle's T, K")
    p.add_argument("--reflection", choices=REFLECTIONS, default="specular")
    p.add_argument("--rays", type=int, default=100_000)
    p.add_argument("--max-reflections", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sampling", choices=SAMPLINGS, default="random")
    p.add_argument("--position", type=float, nargs=3, default=(0.0, 0.0, 0.0),
                   metavar=("X", "Y", "Z"), help="a point on the beam axis, m")
    p.add_argument("--direction", type=float, nargs=3, default=(0.0, 0.0, -1.0),
                   metavar=("X", "Y", "Z"))
    p.add_argument("--waist-z", type=float, default=None, help="focused beam: waist z, m")
    p.add_argument("--m2", type=float, default=1.0, help="beam quality M² (focused beam)")
    p.add_argument("--wavelength", type=float, default=1.064e-6, help="m (focused beam)")
    p.add_argument("--polarisation", choices=POLARISATIONS, default="unpolarised")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--out", required=True, help="output folder")
    return p


def trace_command(argv) -> int:
    """Run ``raytracer-client trace`` with ``argv`` (the words after ``trace``); return 0.

    Bad options exit through argparse (status 2); a bad mesh or value exits with status 2 and
    a message naming what is wrong.
    """
    parser = _parser()
    args = parser.parse_args(list(argv))
    try:
        triangles = read_stl(args.mesh)
        if args.absorptivity is not None:
            optics = ConstantAbsorptivity(args.absorptivity)
        elif args.optics is not None:
            optics = OpticsTable.from_csv(args.optics, polarisation=args.polarisation)
        else:
            optics = OpticsTable.builtin("iron", polarisation=args.polarisation)
        beam = Beam(power_W=args.power, spot_diameter_m=args.spot_diameter, profile=args.profile,
                    position=tuple(args.position), direction=tuple(args.direction),
                    waist_z=args.waist_z, m2=args.m2, wavelength_m=args.wavelength)
        temperature = np.full(triangles.shape[0], args.temperature)
        result = trace(triangles, temperature, beam, optics, n_rays=args.rays,
                       max_reflections=args.max_reflections, seed=args.seed,
                       reflection=args.reflection, sampling=args.sampling,
                       n_threads=args.threads)
    except ValueError as err:
        parser.exit(2, f"raytracer-client trace: error: {err}\n")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    np.save(out / "intensity.npy", result.intensity)
    summary = result.summary()
    summary["mesh"] = str(args.mesh)
    summary["n_triangles"] = int(triangles.shape[0])
    (out / "result.json").write_text(json.dumps(summary, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(trace_command(sys.argv[1:]))
