"""Drilling speed of a run's keyhole beside the two energy-balance bounds.

    python benchmarks/drilling_bounds.py RUN_DIR [RUN_DIR ...]

A keyhole deepens at most as fast as the absorbed intensity can bring the material at its
floor to the state in which it leaves (a 1D energy balance per unit area of the floor,
no conduction loss — e.g. Semak & Matsunawa, J. Phys. D 30 (1997) 2541, eq. 1 and §3):

* **melt expulsion** (the recoil pressure pushes the melt aside as soon as it is liquid):
  ``V_melt = I_abs / (rho_s (h_liq − h_0))``;
* **evaporation** (the floor leaves as vapour only):
  ``V_evap = I_abs / (rho_s (h_ev1 − h_0))``,

with the enthalpies of ``sph_server.heat.enthalpy`` (h_liq = end of melting, h_ev1 = end of
evaporation, h_0 = h(T_0) of the plate) and ``I_abs`` the mean absorbed intensity over the
spot: the run's absorbed power over its first exchanges / (π w²), w the spot radius.  The
measured speed is the least-squares slope of the axial depth against time over the
exchanges before the keyhole reaches 80 % of the plate's thickness.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def bounds(run_dir: Path) -> dict:
    from sph_server.heat import enthalpy as en
    from sph_server.base.materials import load_material

    run_dir = Path(run_dir)
    s = json.loads((run_dir / "summary.json").read_text())
    sc = json.loads((run_dir / "scene_resolved.json").read_text())["scene"]
    mat = load_material(sc["material"])
    par = en.thermo_params_table([mat])[0]
    T0 = min(b["temperature"] for b in sc["box"] if b["kind"] == "solid")
    h0 = en.enthalpy_from_temperature(T0, par)
    w = sc["laser"]["spot_diameter_m"] / 2
    log = [e for e in s["exchange_log"] if "absorbed_W" in e]
    thick = max(b["upper"][-1] - b["lower"][-1] for b in sc["box"] if b["kind"] == "solid")
    kh = [k for k in s["keyhole"] if k["depth_m"] < 0.8 * thick]
    # stop at the first exchange past 80 % of the plate (later ones measure a pierced plate)
    first_deep = next((k["t"] for k in s["keyhole"] if k["depth_m"] >= 0.8 * thick), math.inf)
    kh = [k for k in kh if k["t"] < first_deep]
    t = np.array([k["t"] for k in kh])
    d = np.array([k["depth_m"] for k in kh])
    used = [e for e in log if e["t"] < first_deep]
    I_abs = float(np.mean([e["absorbed_W"] for e in used])) / (math.pi * w * w)
    v = float(np.polyfit(t, d, 1)[0]) if len(t) >= 2 else float("nan")
    return {"run": run_dir.name, "material": mat.name, "I_abs_W_m2": I_abs,
            "v_melt_m_s": I_abs / (mat.rho_s * (en.h_liquidus(par) - h0)),
            "v_evap_m_s": I_abs / (mat.rho_s * (en.h_evap_end(par) - h0)),
            "v_measured_m_s": v, "t_window_s": (float(t[0]), float(t[-1])) if len(t) else None}


def main(argv=None):
    dirs = (argv if argv is not None else sys.argv[1:])
    if not dirs:
        print(__doc__)
        return 2
    print("| run | material | mean absorbed intensity [W/m²] | V_evap [m/s] | V_melt [m/s] | "
          "measured [m/s] (window) |")
    print("|---|---|---|---|---|---|")
    for d in dirs:
        b = bounds(Path(d))
        win = (f"{b['t_window_s'][0] * 1e3:g}–{b['t_window_s'][1] * 1e3:g} ms"
               if b["t_window_s"] else "–")
        print(f"| {b['run']} | {b['material']} | {b['I_abs_W_m2']:.3g} | {b['v_evap_m_s']:.3f} | "
              f"{b['v_melt_m_s']:.2f} | {b['v_measured_m_s']:.2f} ({win}) |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
