"""How much matter had left the plate by each VTK frame of a run (docs/results.md, issue 11 item 5).

    python benchmarks/frame_mass.py DIR [DIR ...]      # run folders written by ``keyhole run``

For each run folder it reads the frames listed in ``particles.pvd`` and prints, for each frame
time t, M(0) − M(t): the mass of all particles in the first frame minus that in the frame at t,
in µg for the full body (times ``summary.json`` → ``symmetry.full_body_factor`` on a domain
with symmetry planes). Wall particles never change, so this is the matter that left: spatter
deleted beyond the region's margin, particles taken out for their density, and vapour (the
vapour mass flux lowers a particle's mass before it is deleted).
"""

from __future__ import annotations

import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import meshio
import numpy as np


def frame_list(folder: Path) -> list[tuple[float, Path]]:
    """(time s, frame file) of every data set in the run's ``particles.pvd``, in time order."""
    pvd = folder / "particles.pvd"
    if not pvd.is_file():
        raise SystemExit(f"{folder}: no particles.pvd (was the run written with VTK frames?)")
    sets = ET.parse(pvd).getroot().iter("DataSet")
    return sorted((float(d.get("timestep")), folder / d.get("file")) for d in sets)


def full_body_factor(folder: Path) -> int:
    """The full body over the simulated part: 2 per symmetry plane (4 on a quarter plate).

    From ``summary.json`` → ``symmetry.full_body_factor``; for a run without a summary (cut
    short, or still going) from its ``scene_resolved.json`` → ``domain.symmetry``."""
    summary = folder / "summary.json"
    if summary.is_file():
        return int(json.loads(summary.read_text()).get("symmetry", {}).get("full_body_factor", 1))
    scene = folder / "scene_resolved.json"
    if scene.is_file():
        resolved = json.loads(scene.read_text())
        planes = (resolved.get("scene", resolved).get("domain") or {}).get("symmetry") or []
        return 2 ** len(planes)
    raise SystemExit(f"{folder}: neither summary.json nor scene_resolved.json")


def mass_left(folder) -> list[tuple[float, float]]:
    """(t s, M(0) − M(t) kg, full body) for every frame of the run folder."""
    folder = Path(folder)
    factor = full_body_factor(folder)
    rows, m0 = [], None
    for t, path in frame_list(folder):
        m = float(np.sum(meshio.read(path).point_data["m"]))
        m0 = m if m0 is None else m0
        rows.append((t, (m0 - m) * factor))
    return rows


def main(argv=None) -> int:
    folders = sys.argv[1:] if argv is None else argv
    if not folders:
        print(__doc__)
        return 2
    for folder in folders:
        rows = mass_left(folder)
        cells = "  ".join(f"{t * 1e3:.3f} ms: {dm * 1e9:.1f} µg" for t, dm in rows)
        print(f"{folder}  {cells}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
