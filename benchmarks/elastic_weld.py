"""A weld with the elastic solid against the same weld with the rigid one: one run, a ratio.

Runs each scene twice through ``keyhole run`` (server + ray-tracer client, as a user would),
back to back: as it is (``[physics] solid = "rigid"``, the default) and with
``solid = "elastic"`` in ``[physics]`` and ``solid_substeps`` (default ``"auto"``) in
``[solver]``, everything else the same, cut to ``--end`` seconds of simulated time. Reported
per scene and variant, from ``summary.json`` and the children's CPU time
(``resource.getrusage(RUSAGE_CHILDREN)``, server and client together):

* CPU time and wall time, and the elastic/rigid ratio of the CPU time (the target of issue 17
  is <= 2);
* melt steps, rejected steps (non-finite states, or solid substeps that moved past the
  neighbour skin on a fresh list: each halves dt), the smallest dt, the governing limits;
* the solid substeps (``stability.solid_substeps``: max, mean, total).

Scenes (``--scene``, repeatable; default the first two):

* ``tiny`` — ``tests/data/tiny_spot_weld.toml`` as shipped (one wall layer under the plate);
* ``tiny3`` — the same with its wall three layers thick (120 µm, more than the kernel's
  2.6 dx support): the clamp of the elastic solid needs a wall as thick as the support
  (``docs/results.md``, issue-17 section);
* ``quick`` — ``scenes/quick_spot_weld.toml`` (its wall is three layers of 50 µm).

Usage::

    python benchmarks/elastic_weld.py [--scene tiny3 --scene quick] [--end 3e-5]
        [--substeps auto] [--out /work/runs/elastic2/bench] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCENES = {
    "tiny": ("tests/data/tiny_spot_weld.toml", None),
    "tiny3": ("tests/data/tiny_spot_weld.toml",
              ("lower = [-2.4e-4, -2.4e-4, -2.8e-4]", "lower = [-2.4e-4, -2.4e-4, -3.6e-4]")),
    "quick": ("scenes/quick_spot_weld.toml", None),
}


def scene_text(name: str, end: float, elastic: bool, substeps: str) -> str:
    """The TOML of scene ``name`` cut to ``end`` s, rigid or elastic."""
    path, edit = SCENES[name]
    text = (ROOT / path).read_text()
    if edit is not None:
        if text.count(edit[0]) != 1:
            raise SystemExit(f"{path}: expected one line {edit[0]!r} to edit")
        text = text.replace(edit[0], edit[1])
    text, n = re.subn(r"(?m)^end_time\s*=.*$", f"end_time = {end!r}", text)
    if n != 1:
        raise SystemExit(f"{path}: no end_time line")
    if elastic:
        sub = substeps if substeps == "auto" else int(substeps)
        for section, line in (("physics", 'solid = "elastic"'),
                              ("solver", f"solid_substeps = {json.dumps(sub)}")):
            text, n = re.subn(rf"(?m)^\[{section}\]\s*$", f"[{section}]\n{line}", text)
            if n != 1:
                raise SystemExit(f"{path}: needs one [{section}] section")
    # relative includes / data paths of the shipped scene resolve from its own folder
    return text


def run_one(text: str, folder: Path) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    scene = folder / "scene.toml"
    scene.write_text(text)
    out = folder / "out"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c",
                           "import sys; from sph_server.cli import keyhole_main; "
                           "sys.exit(keyhole_main(sys.argv[1:]))", "run", str(scene),
                           "--out", str(out), "--no-progress", "--force"],
                          cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        return {"error": (proc.stderr or proc.stdout)[-2000:], "wall_s": wall}
    summary = json.loads((out / "summary.json").read_text())
    st = summary["stability"]
    return {"cpu_s": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
            "wall_s": wall, "steps": summary["steps"], "rejected": st["rejected_steps"],
            "smallest_dt": st["smallest_dt"], "governing": st["governing"],
            "solid_substeps": st.get("solid_substeps"), "out": str(out)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", action="append", choices=sorted(SCENES))
    ap.add_argument("--end", type=float, default=3e-5, help="simulated seconds (default 3e-5)")
    ap.add_argument("--substeps", default="auto", help='solid_substeps: N or "auto"')
    ap.add_argument("--out", default=None, help="folder for the runs (default: a temporary one)")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    names = args.scene or ["tiny", "tiny3"]
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="elastic-weld-"))
    results = {}
    for name in names:
        res = {}
        for variant in ("rigid", "elastic"):
            text = scene_text(name, args.end, variant == "elastic", args.substeps)
            res[variant] = run_one(text, base / name / variant)
            r = res[variant]
            if "error" in r:
                print(f"{name:6s} {variant:8s} FAILED after {r['wall_s']:.0f} s:\n{r['error']}")
                continue
            sub = r["solid_substeps"]
            sub_s = f"substeps max {sub['max']} mean {sub['mean']:.1f}" if sub else ""
            print(f"{name:6s} {variant:8s} cpu {r['cpu_s']:8.1f} s  wall {r['wall_s']:7.1f} s  "
                  f"steps {r['steps']:6d}  rejected {r['rejected']:5d}  "
                  f"dt_min {r['smallest_dt']:.2e}  {sub_s}", flush=True)
        if "cpu_s" in res["rigid"] and "cpu_s" in res["elastic"]:
            res["ratio_cpu"] = res["elastic"]["cpu_s"] / res["rigid"]["cpu_s"]
            print(f"{name:6s} elastic / rigid CPU time: {res['ratio_cpu']:.1f}x", flush=True)
        results[name] = res
    record = {"end_time": args.end, "substeps": args.substeps, "scenes": results,
              "load_avg": os.getloadavg(), "cpus": os.cpu_count()}
    if args.json:
        Path(args.json).write_text(json.dumps(record, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
