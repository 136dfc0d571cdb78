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
* the solid substeps (``stability.solid_substeps``: max, mean, total) and, for the elastic
  runs, the quasi-static measures of the mass scaling (``stability.solid_mass_scaling``:
  kinetic/elastic energy, lowest-period estimate, thermal time);
* the answers: the keyhole depth at the end (``summary.json``'s last ``keyhole`` entry), the
  absorbed energy, the surface bulge (the rise ``z + dx/2`` of the never-melted solid
  particles of the top layer, ``z > -dx``: max and mean, from ``final_particles.npz``) and
  the largest von Mises stress ``sqrt(3/2 S:S)`` of the solid (``checkpoint.npz``), the share
  of the solid above 5 GPa, and the count of matter particles (kind 0) below the top face of
  the wall (a plate that came apart, or melt that ran down past the plate).

``--support`` sets ``[physics] solid_support`` of the elastic runs (``clamp``, the default, or
``contact``: the frictionless contact of ``sph_server.solid.elastic_solid``).

``--conduction-tolerance TAU`` (repeatable; default 0 only) sets ``[solver]
solid_conduction_tolerance`` of the elastic runs: each mass scaling runs once per TAU, in the
order given (``elastic_s<s>`` for 0, ``elastic_s<s>_tau<TAU>`` otherwise), and the table gives
each answer with its difference to the previous row; ``--conduction-density-tolerance``
sets ``solid_conduction_density_tolerance`` of those with a TAU.

``--rigid-seeds N`` adds N rigid runs with other ray seeds: the table's spread row is the
Monte-Carlo scatter of each answer.  With ``--mass-scaling`` given several times (``[solver] solid_mass_scaling = s``, default 1)
the elastic variant runs once per value, after the one rigid run, and a table gives each
answer per s with its difference to the previous s (the convergence in s).

Scenes (``--scene``, repeatable; default the first two):

* ``tiny`` — ``tests/data/tiny_spot_weld.toml`` as shipped (one wall layer under the plate);
* ``tiny3`` — the same with its wall three layers thick (120 µm, more than the kernel's
  2.6 dx support): the clamp of the elastic solid needs a wall as thick as the support
  (``docs/results.md``, issue-17 section);
* ``quick`` — ``scenes/quick_spot_weld.toml`` (its wall is three layers of 50 µm).

Usage::

    python benchmarks/elastic_weld.py [--scene tiny3 --scene quick] [--end 3e-5]
        [--substeps auto] [--mass-scaling 1 --mass-scaling 16] [--out /work/runs/elastic2/bench]
        [--conduction-tolerance 0 --conduction-tolerance 0.05] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

SCENES = {
    "tiny": ("tests/data/tiny_spot_weld.toml", None),
    "tiny3": ("tests/data/tiny_spot_weld.toml",
              ("lower = [-2.4e-4, -2.4e-4, -2.8e-4]", "lower = [-2.4e-4, -2.4e-4, -3.6e-4]")),
    "quick": ("scenes/quick_spot_weld.toml", None),
}


def scene_text(name: str, end: float, elastic: bool, substeps: str, mass_scaling: float = 1.0,
               seed: int = 0, support: str = "clamp", tau: float = 0.0,
               tau_rho: float | None = None, formulation: str = "updated") -> str:
    """The TOML of scene ``name`` cut to ``end`` s, rigid or elastic (with ``solid_substeps``,
    ``solid_mass_scaling``, ``solid_conduction_tolerance = tau`` when not 0, with
    ``solid_conduction_density_tolerance = tau_rho`` when given, and ``[physics]
    solid_support``, ``[solver] solid_formulation`` when not "updated"), its ray tracer's
    ``[laser] seed`` set when not 0."""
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
        solver = f"solid_substeps = {json.dumps(sub)}\nsolid_mass_scaling = {float(mass_scaling)!r}"
        if formulation != "updated":
            solver += f"\nsolid_formulation = {json.dumps(formulation)}"
        if tau:
            solver += f"\nsolid_conduction_tolerance = {float(tau)!r}"
            if tau_rho is not None:
                solver += f"\nsolid_conduction_density_tolerance = {float(tau_rho)!r}"
        for section, line in (("physics", f'solid = "elastic"\nsolid_support = "{support}"'),
                              ("solver", solver)):
            text, n = re.subn(rf"(?m)^\[{section}\]\s*$", f"[{section}]\n{line}", text)
            if n != 1:
                raise SystemExit(f"{path}: needs one [{section}] section")
    if seed:
        if re.search(r"(?m)^seed\s*=", text):
            raise SystemExit(f"{path}: has a seed line already")
        text, n = re.subn(r"(?m)^\[laser\]\s*$", f"[laser]\nseed = {int(seed)}", text)
        if n != 1:
            raise SystemExit(f"{path}: needs one [laser] section")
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
            "solid_substeps": st.get("solid_substeps"),
            "solid_mass_scaling": st.get("solid_mass_scaling"), "out": str(out),
            **answers(out, summary)}


def answers(out: Path, summary: dict) -> dict:
    """Depth (m), absorbed energy (J), surface bulge max / mean (m), the largest von Mises
    stress of the solid (Pa), its share above 5 GPa and the matter below the wall's top face
    of a finished run in ``out`` (module docstring)."""
    kh = summary.get("keyhole") or []
    f = np.load(out / "final_particles.npz")
    dx = float(f["dx"])
    solid = (f["kind"] == 0) & (f["phase"] == 0)
    top = solid & (f["n_transitions"] == 0) & (f["x"][:, 2] > -dx)
    rise = f["x"][top, 2] + 0.5 * dx
    ck = np.load(out / "checkpoint.npz")
    vm = {"": 0.0, "_top": 0.0, "_bottom": 0.0}
    above = 0.0
    if "solid_S" in ck.files and solid.any():
        S = ck["solid_S"][solid]
        z = f["x"][solid, 2]
        z_lo = f["x"][f["kind"] == 0, 2].min()
        vms = np.sqrt(1.5 * np.einsum("nij,nij->n", S, S))
        # the upper half of the plate (the heated side) and its lowest layer (on the clamp)
        vm = {"": float(vms.max()), "_top": float(vms[z > 0.5 * z_lo].max(initial=0.0)),
              "_bottom": float(vms[z < z_lo + dx].max(initial=0.0))}
        above = float(np.mean(vms > 5e9))
    walls = f["kind"] == 2
    face = f["x"][walls, 2].max() + 0.5 * dx if walls.any() else -np.inf  # the wall's top face
    below = int(np.count_nonzero((f["kind"] == 0) & (f["x"][:, 2] < face)))
    return {"depth_m": kh[-1]["depth_m"] if kh else 0.0,
            "absorbed_J": summary["energy"].get("absorbed_J", 0.0),
            "bulge_max_m": float(rise.max()) if rise.size else 0.0,
            "bulge_mean_m": float(rise.mean()) if rise.size else 0.0,
            "solid_above_5GPa": above, "matter_below_wall_top": below,
            **{f"von_mises{k}_max_Pa": v for k, v in vm.items()}}


#: the answers of the convergence table: key, heading, scale, unit
ANSWERS = [("depth_m", "depth", 1e6, "um"), ("absorbed_J", "absorbed", 1e3, "mJ"),
           ("bulge_max_m", "bulge max", 1e6, "um"), ("bulge_mean_m", "bulge mean", 1e6, "um"),
           ("von_mises_max_Pa", "von Mises max", 1e-6, "MPa"),
           ("von_mises_top_max_Pa", "vM max, upper half", 1e-6, "MPa"),
           ("von_mises_bottom_max_Pa", "vM max, lowest layer", 1e-6, "MPa"),
           ("solid_above_5GPa", "solid > 5 GPa", 100.0, "%"),
           ("matter_below_wall_top", "matter below the wall's top", 1.0, "particles")]


def elastic_variant(s: float, tau: float = 0.0) -> str:
    """The results' key of the elastic run with mass scaling s and conduction tolerance tau."""
    return f"elastic_s{s:g}" + (f"_tau{tau:g}" if tau else "")


def convergence_table(name: str, res: dict, values: list, taus=(0.0,)) -> str:
    """Markdown table of the answers per mass scaling s and conduction tolerance tau
    (differences to the previous row), with the cost ratio to the rigid run."""
    head = "| s | " + " | ".join(f"{h} ({u})" for _, h, _, u in ANSWERS)
    lines = [head + " | substeps mean | rejected | KE/E_el mean | period / thermal time "
             "| CPU elastic/rigid |", "|" + "---|" * (len(ANSWERS) + 6)]
    rigid = res.get("rigid", {})
    if "cpu_s" in rigid:
        lines.append("| rigid | " + " | ".join(f"{rigid[k] * sc:.4g}" for k, _, sc, _ in ANSWERS)
                     + f" | — | {rigid['rejected']} | — | — | 1 |")
    seeds = sorted(k for k in res if k.startswith("rigid_seed") and "cpu_s" in res[k])
    if seeds and "cpu_s" in rigid:
        runs = [rigid] + [res[k] for k in seeds]
        lines.append(f"| rigid, spread over {len(runs)} ray seeds | "
                     + " | ".join(f"{(max(r[k] for r in runs) - min(r[k] for r in runs)) * sc:.2g}"
                                  for k, _, sc, _ in ANSWERS) + " | — | — | — | — | — |")
    prev = None
    for s, tau in ((s, tau) for s in values for tau in taus):
        label = f"{s:g}" + (f", tau {tau:g}" if tau else "")
        r = res.get(elastic_variant(s, tau), {})
        if "cpu_s" not in r:
            lines.append(f"| {label} | failed |")
            continue
        cells = []
        for k, _, sc, _ in ANSWERS:
            cell = f"{r[k] * sc:.4g}"
            if prev is not None:
                cell += f" ({(r[k] - prev[k]) * sc:+.2g})"
            cells.append(cell)
        sub = r["solid_substeps"]
        qs = r["solid_mass_scaling"] or {}
        ke = (qs.get("kinetic_over_elastic") or {}).get("mean")
        t_th = qs.get("thermal_time_s")
        per = f"{qs['lowest_period_s'] / t_th:.3g}" if t_th else "—"
        ratio = r["cpu_s"] / rigid["cpu_s"] if "cpu_s" in rigid else math.nan
        lines.append(f"| {label} | " + " | ".join(cells)
                     + f" | {sub['mean']:.1f} | {r['rejected']} | "
                     + (f"{ke:.3g}" if ke is not None else "—") + f" | {per} | {ratio:.2f} |")
        prev = r
    return f"{name}:\n" + "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", action="append", choices=sorted(SCENES))
    ap.add_argument("--end", type=float, default=3e-5, help="simulated seconds (default 3e-5)")
    ap.add_argument("--substeps", default="auto", help='solid_substeps: N or "auto"')
    ap.add_argument("--mass-scaling", type=float, action="append", default=None,
                    help="solid_mass_scaling s of the elastic runs (repeatable; default 1)")
    ap.add_argument("--support", choices=["clamp", "contact"], default="clamp",
                    help="[physics] solid_support of the elastic runs (default clamp)")
    ap.add_argument("--rigid-seeds", type=int, default=0,
                    help="more rigid runs with [laser] seed = 1..N: the Monte-Carlo scatter")
    ap.add_argument("--conduction-tolerance", type=float, action="append", default=None,
                    help="[solver] solid_conduction_tolerance of the elastic runs (repeatable; "
                         "default 0)")
    ap.add_argument("--conduction-density-tolerance", type=float, default=None,
                    help="[solver] solid_conduction_density_tolerance of the runs with a "
                         "conduction tolerance (default: unset, the tolerance itself)")
    ap.add_argument("--formulation", choices=["updated", "total_lagrangian"], default="updated",
                    help="[solver] solid_formulation of the elastic runs (default updated)")
    ap.add_argument("--out", default=None, help="folder for the runs (default: a temporary one)")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    names = args.scene or ["tiny", "tiny3"]
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="elastic-weld-"))
    scalings = args.mass_scaling or [1.0]
    for s in scalings:
        if not (s > 0 and math.isfinite(s)):
            ap.error(f"--mass-scaling must be a finite number > 0, got {s}")
    taus = args.conduction_tolerance or [0.0]
    results = {}
    tables = []
    for name in names:
        res = {}
        variants = ([("rigid", False, 1.0, 0, 0.0)]
                    + [(f"rigid_seed{k}", False, 1.0, k, 0.0)
                       for k in range(1, args.rigid_seeds + 1)]
                    + [(elastic_variant(s, tau), True, s, 0, tau) for s in scalings
                       for tau in taus])
        for variant, elastic, s, seed, tau in variants:
            text = scene_text(name, args.end, elastic, args.substeps, s, seed, args.support, tau,
                              args.conduction_density_tolerance, args.formulation)
            res[variant] = run_one(text, base / name / variant)
            r = res[variant]
            if "error" in r:
                print(f"{name:6s} {variant:11s} FAILED after {r['wall_s']:.0f} s:\n{r['error']}")
                continue
            sub = r["solid_substeps"]
            sub_s = f"substeps max {sub['max']} mean {sub['mean']:.1f}" if sub else ""
            print(f"{name:6s} {variant:18s} cpu {r['cpu_s']:8.1f} s  wall {r['wall_s']:7.1f} s  "
                  f"steps {r['steps']:6d}  rejected {r['rejected']:5d}  "
                  f"dt_min {r['smallest_dt']:.2e}  {sub_s}", flush=True)
            if elastic and "cpu_s" in res["rigid"]:
                r["ratio_cpu"] = r["cpu_s"] / res["rigid"]["cpu_s"]
                print(f"{name:6s} {variant:11s} elastic / rigid CPU time: {r['ratio_cpu']:.2f}x",
                      flush=True)
        results[name] = res
        tables.append(convergence_table(name, res, scalings, taus))
        print(tables[-1], flush=True)
    record = {"end_time": args.end, "substeps": args.substeps, "mass_scaling": scalings,
              "support": args.support, "formulation": args.formulation,
              "conduction_tolerance": taus,
              "conduction_density_tolerance": args.conduction_density_tolerance,
              "scenes": results, "tables": tables, "load_avg": os.getloadavg(),
              "cpus": os.cpu_count()}
    if args.json:
        Path(args.json).write_text(json.dumps(record, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
