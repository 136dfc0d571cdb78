"""How the recoil pressure and the keyhole depend on the time step, in the coupled solver.

    python benchmarks/recoil_keyhole_dt.py [--scene tests/data/e2e_spot_weld.toml]

Runs the scene with recoil in the paper's eq. 4 form and in the Δt-consistent increment form
(``[physics] recoil_mode``), each with the time step capped at several ``solver.dt_max``
values below the acoustic limit, in-process (the client's tracing path without sockets,
``tests/direct_exchange.py``). Prints a markdown table: the keyhole depth along the axis at the
end, the largest and the mean recoil pressure on the evaporating surface particles over the
last exchange interval, the number of particle-steps where eq. 5 had no root, and the wall time.
"""

from __future__ import annotations

import argparse
import copy
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from sph_server.run.runner import CoupledRun  # noqa: E402
from sph_server.base.scene import scene_from_dict  # noqa: E402
from tests.direct_exchange import DirectExchange  # noqa: E402


def run_case(doc: dict, mode: str, dt_max: float | None, path: str) -> dict:
    d = copy.deepcopy(doc)
    d["physics"]["recoil_mode"] = mode
    if dt_max is not None:
        d["solver"]["dt_max"] = dt_max
    d["output"] = {"vtk": False}
    scene = scene_from_dict(d, path)
    with tempfile.TemporaryDirectory() as out:
        run = CoupledRun(scene, out)
        rec = run.recoil
        p_max, p_sum, p_n = 0.0, 0.0, 0
        t_last = scene.end_time - scene.sections["coupling"].exchange_interval_s
        orig = rec.after_step

        def after_step(sim):
            nonlocal p_max, p_sum, p_n
            if sim.t > t_last:
                on = rec.p_evap > 0
                if on.any():
                    p_max = max(p_max, float(rec.p_evap.max()))
                    p_sum += float(rec.p_evap[on].sum())
                    p_n += int(on.sum())
            orig(sim)

        rec.after_step = after_step
        t0 = time.perf_counter()
        s = run.run(DirectExchange(run))
        wall = time.perf_counter() - t0
    return {"mode": mode, "dt_max": dt_max, "depth_um": s["keyhole"][-1]["depth_m"] * 1e6,
            "p_max": p_max, "p_mean": p_sum / p_n if p_n else 0.0,
            "smallest_dt": s["stability"]["smallest_dt"], "steps": s["steps"],
            "evaporated": s["particles_evaporated"], "ejected": s.get("particles_ejected", 0),
            "unconverged": rec.unconverged,
            "wall_s": wall}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(ROOT / "tests" / "data" / "e2e_spot_weld.toml"))
    ap.add_argument("--dt-max", type=float, nargs="+", default=[None, 3e-8, 1.5e-8])
    args = ap.parse_args(argv)
    doc = tomllib.loads(Path(args.scene).read_text())
    print("| recoil form | dt_max [s] | smallest dt [s] | steps | depth at end [µm] | max p_s [Pa] "
          "| mean p_s [Pa] | no root (evaluations) | evaporated | ejected | wall [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for mode in ("increment", "eq4"):
        for dt_max in args.dt_max:
            r = run_case(doc, mode, dt_max, args.scene)
            print(f"| {mode} | {'acoustic' if dt_max is None else f'{dt_max:.1e}'} | {r['smallest_dt']:.2e} "
                  f"| {r['steps']} | {r['depth_um']:.0f} | {r['p_max']:.2e} | {r['p_mean']:.2e} "
                  f"| {r['unconverged']} | {r['evaporated']} | {r['ejected']} | {r['wall_s']:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
