"""The keyhole front frame by frame: heating, evaporation and recoil of its surface particles.

    python benchmarks/front_state.py DIR [DIR ...]           # run folders written by ``keyhole run``
    python benchmarks/front_state.py --tip 2 --json OUT.json DIR ...

(docs/results.md, "The keyhole front against dx", issue 11 ninth pass.) For every VTK frame of
``particles.pvd`` it classifies the plate's surface and prints, for two sets of surface particles,

* **beam**: mobile matter particles on the surface (below), in the bulk, within the laser spot's
  radius r_spot (``laser.spot_diameter_m`` / 2) of the beam axis x = y = 0, with an outward
  normal that has a component up (n_z > 0: they face into the keyhole, not the plate's inside);
* **tip**: those of the beam set within ``--tip`` dx (default 2) above the deepest one (the
  front's bottom, z_tip),

their count N; mean and max T; the mean and max T_surface of those with T_surface > 0; the
fractions with p_recoil > 0 and with p_evap > 0; the recoil force on them, total
F = Σ p_recoil dx² and its downward component F_z = Σ p_recoil dx² n_z; the evaporation power
Q_s; the absorbed (laser) power P = Σ q_source m; Q_s / P; the mean enthalpy h − h_ev0 relative to
the start of evaporation; and the heating time t_ev = (h_ev0 − h) / q_source, the median over
the set's particles below h_ev0 (the time the laser alone would take to bring them to the
evaporation state). Powers and forces are for the full body (× ``symmetry.full_body_factor``,
4 on the quarter plate). Per frame it prints too the plate's totals (all particles): P, Q_s,
Q_s / P and Σ F_i, the front's downward speed (z_tip of the previous frame minus this one's,
over the frame interval) and the mean and max speed |v| and mean v_z of the tip set.

What the frame fields mean (``sph_server/run/loop.py`` ``_extra_fields``;
``sph_server/surface/recoil_pressure.py``, ``recoil_spreading.py``; they are the values of the
recoil term's last evaluation, the last step before the frame):

* ``p_evap`` (Pa): eq. 2's p_s,i of an evaporating particle i — a mobile liquid surface particle
  on the evaporation plateau h_ev0 ≤ h < h_ev1 whose net heating rate dh_i is > 0
  (``recoil_mode = "increment"``: Q_s,i = m_i dh_i, the laser and conduction it takes up);
  0 for every other particle. Its force is F_i = p_s,i A, A = dx² (``recoil_area =
  "particle"``).
* ``T_surface`` (K): the T_s of eq. 5 for that particle (0 elsewhere).
* ``p_recoil`` (Pa): the pressure received, Σ f_j / dx², f_j the shares of the F_i spread over
  the facing surface particles within reach; it acts along the receiver's inward normal, so
  Σ_j p_recoil_j dx² = Σ_i F_i.
* ``q_source`` (W/kg): the laser heat source; Σ q_source m is the absorbed power deposited.
* ``h`` (J/kg): specific enthalpy; h_ev0 = h at T_vap in the liquid (``sph_server.heat.enthalpy``).

Q_s,i is recovered from the frame by inverting eq. 2: p_s = Q_s / (A H_v) √(π k_B T_s / (2 m_v))
⇒ Q_s = p_s A H_v / √(π k_B T_s / (2 m_v)) (physics_data.md §3.2; Chen & Wang 2001).

Surface particles: the cover-vector and scan-cone test of the recoil term (paper eqs. 11–12,
``sph_server.surface.surface_detection.detect_surface``, radius 2h, cone 60°), on the frame's
particles with their mirror images across the symmetry planes (so the planes are not surfaces).
Bulk: at least 4 other particles within 1.5 dx (as ``benchmarks/melt_film.py``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

K_B = 1.380649e-23  # J/K (sph_server.surface.recoil.K_B)
KIND_MATTER = 0  # sph_server/base/particles.py
BULK_NEIGHBOURS = 4
SETS = ("beam", "tip")


@dataclass
class SetState:
    """One set of front particles in one frame (full-body powers and forces)."""

    n: int = 0
    T_mean: float = math.nan
    T_max: float = math.nan
    Ts_mean: float = math.nan  # over particles with T_surface > 0
    Ts_max: float = math.nan
    frac_recoil: float = math.nan  # p_recoil > 0
    frac_evap: float = math.nan  # p_evap > 0
    F_N: float = 0.0  # Σ p_recoil dx²
    Fz_N: float = 0.0  # Σ p_recoil dx² n_z, downward
    Qs_W: float = 0.0
    P_W: float = 0.0  # Σ q_source m
    dh_ev_kJkg: float = math.nan  # mean h − h_ev0
    t_ev_s: float = math.nan  # median (h_ev0 − h)/q_source below h_ev0
    v_mean: float = math.nan
    v_max: float = math.nan
    vz_mean: float = math.nan
    z_min: float = math.nan


@dataclass
class FrameState:
    t: float
    beam: SetState
    tip: SetState
    P_total_W: float
    Qs_total_W: float
    F_total_N: float
    front_speed: float = math.nan  # m/s, from z_tip of the previous frame


def evaporation_power(p_evap, T_surface, area, H_v, m_v):
    """Q_s (W) from eq. 2 inverted: p_s A H_v / √(π k_B T_s/(2 m_v)); 0 where p_evap ≤ 0.

    p_evap, T_surface : (n,) float64, Pa and K; area : m²; H_v : J/kg; m_v : kg."""
    p = np.asarray(p_evap, dtype=np.float64)
    T = np.asarray(T_surface, dtype=np.float64)
    out = np.zeros_like(p)
    ok = (p > 0.0) & (T > 0.0)
    out[ok] = p[ok] * area * H_v / np.sqrt(math.pi * K_B * T[ok] / (2.0 * m_v))
    return out


def surface_and_normals(x, support, axes=(0, 1), theta_rad=math.pi / 3):
    """Surface flags and outward normals of the particles x (n, 3) m, with mirror images
    across the planes x_a = 0 for a in axes; the cover-vector test within ``support`` m
    (``sph_server.surface.surface_detection.detect_surface``). Returns ((n,) bool, (n, 3))."""
    from sph_server.surface.surface_detection import detect_surface

    n = x.shape[0]
    imgs = [x]
    for k in range(1, 2 ** len(axes)):   # every non-empty subset of the planes
        flip = [a for b, a in enumerate(axes) if k >> b & 1]
        s = np.ones(3)
        s[flip] = -1.0
        near = np.all(np.abs(x[:, flip]) < support, axis=1)
        imgs.append(x[near] * s)
    xa = np.ascontiguousarray(np.concatenate(imgs))
    tree = cKDTree(xa)
    lists = tree.query_ball_point(xa[:n], support)
    counts = np.array([len(li) - 1 for li in lists], dtype=np.int64)
    start = np.zeros(xa.shape[0] + 1, dtype=np.int64)
    start[1:n + 1] = np.cumsum(counts)
    start[n + 1:] = start[n]
    idx = np.fromiter((j for i, li in enumerate(lists) for j in li if j != i), dtype=np.int32,
                      count=int(start[n]))
    cand = np.zeros(xa.shape[0], dtype=np.bool_)
    cand[:n] = True
    surf, normal = detect_surface(xa, start, idx, support, theta_rad, candidate_mask=cand)
    return surf[:n], normal[:n]


def _set_state(sel, d, normal, dx, factor, h_ev0, Qs, z=None) -> SetState:
    s = SetState(n=int(sel.sum()))
    if s.n == 0:
        return s
    T, Ts = d["T"][sel], d["T_surface"][sel]
    s.T_mean, s.T_max = float(T.mean()), float(T.max())
    if np.any(Ts > 0):
        s.Ts_mean, s.Ts_max = float(Ts[Ts > 0].mean()), float(Ts.max())
    pr, pe = d["p_recoil"][sel], d["p_evap"][sel]
    s.frac_recoil, s.frac_evap = float(np.mean(pr > 0)), float(np.mean(pe > 0))
    s.F_N = float(np.sum(pr) * dx * dx * factor)
    s.Fz_N = float(np.sum(pr * normal[sel, 2]) * dx * dx * factor)
    s.Qs_W = float(np.sum(Qs[sel]) * factor)
    q, m, h = d["q_source"][sel], d["m"][sel], d["h"][sel]
    s.P_W = float(np.sum(q * m) * factor)
    s.dh_ev_kJkg = float(np.mean(h - h_ev0) * 1e-3)
    below = (h < h_ev0) & (q > 0)
    if np.any(below):
        s.t_ev_s = float(np.median((h_ev0 - h[below]) / q[below]))
    v = d["v"][sel]
    speed = np.linalg.norm(v, axis=1)
    s.v_mean, s.v_max, s.vz_mean = float(speed.mean()), float(speed.max()), float(v[:, 2].mean())
    s.z_min = float(d["x"][sel, 2].min())
    return s


def front_of_frame(d, *, dx, support, r_spot, h_ev0, H_v, m_v, factor=4, tip=2.0,
                   axes=(0, 1)) -> FrameState:
    """The front's state in one frame.

    d : dict of the frame's arrays: ``x`` (n, 3) m and the point data of ``write_vtu``
    (``v`` (n, 3), ``m``, ``h``, ``T``, ``kind``, ``q_source``, ``p_recoil``, ``p_evap``,
    ``T_surface``); dx, support (2h), r_spot in m; h_ev0, H_v in J/kg; m_v in kg;
    factor : full-body factor; tip : the tip set's height above the deepest beam particle, in dx.
    """
    x = d["x"]
    surf, normal = surface_and_normals(x, support, axes)
    matter = d["kind"] == KIND_MATTER
    tree = cKDTree(x)
    n_near = np.array([len(li) - 1 for li in tree.query_ball_point(x, 1.5 * dx)])
    r = np.hypot(x[:, 0], x[:, 1])
    beam = surf & matter & (n_near >= BULK_NEIGHBOURS) & (r < r_spot) & (normal[:, 2] > 0.0)
    Qs = evaporation_power(d["p_evap"], d["T_surface"], dx * dx, H_v, m_v)
    b = _set_state(beam, d, normal, dx, factor, h_ev0, Qs)
    tip_sel = beam & (x[:, 2] < (b.z_min + tip * dx)) if b.n else beam
    ts = _set_state(tip_sel, d, normal, dx, factor, h_ev0, Qs)
    return FrameState(t=float(d.get("t", math.nan)), beam=b, tip=ts,
                      P_total_W=float(np.sum(d["q_source"] * d["m"]) * factor),
                      Qs_total_W=float(np.sum(Qs) * factor),
                      F_total_N=float(np.sum(d["p_recoil"]) * dx * dx * factor))


def _frames(folder: Path):
    import meshio

    sets = ET.parse(folder / "particles.pvd").getroot().iter("DataSet")
    for t, f in sorted((float(s.get("timestep")), folder / s.get("file")) for s in sets):
        mesh = meshio.read(f)
        d = {k: np.asarray(v) for k, v in mesh.point_data.items()}
        d["x"] = np.asarray(mesh.points, dtype=np.float64)
        d["t"] = t
        yield d


def run_constants(folder: Path) -> dict:
    """dx, support 2h, r_spot, full-body factor, symmetry axes and the material's h_ev0, H_v, m_v
    of a run folder (``scene_resolved.json``, and the material it names)."""
    from sph_server.base.materials import load_material
    from sph_server.base.scene import load_scene
    from sph_server.heat.enthalpy import H_EV0, thermo_params

    resolved = json.loads((folder / "scene_resolved.json").read_text())["scene"]
    dx = float(resolved["solver"]["dx"])
    h = float(resolved["solver"].get("h_over_dx", 1.3)) * dx
    planes = (resolved.get("domain") or {}).get("symmetry") or []
    path = json.loads((folder / "run.json").read_text())["scene"]["path"]
    mat = load_material(load_scene(path).material_path())
    return {"dx": dx, "support": 2.0 * h, "r_spot": 0.5 * float(resolved["laser"]["spot_diameter_m"]),
            "factor": 2 ** len(planes), "axes": tuple({"x": 0, "y": 1}[p] for p in planes),
            "h_ev0": float(thermo_params(mat)[H_EV0]), "H_v": float(mat.H_v), "m_v": float(mat.m_v),
            "rho0": float((resolved.get("fluid") or {}).get("rho0") or mat.rho_s)}


def report(folder, *, tip=2.0, out=sys.stdout) -> list[FrameState]:
    folder = Path(folder)
    c = run_constants(folder)
    rows, prev = [], None
    print(f"{folder}  dx = {c['dx'] * 1e6:.0f} µm, r_spot = {c['r_spot'] * 1e6:.0f} µm, "
          f"h_ev0 = {c['h_ev0'] * 1e-3:.0f} kJ/kg, full body x{c['factor']}", file=out)
    head = ("t[ms] set  N  Tmean Tmax  Ts_mean f_rec f_evap  F[mN] Fz[mN]  Qs[W]  P[W]  Qs/P "
            "h-hev0[kJ/kg] t_ev[us] |v|mean |v|max vz  z_tip[um] | plate P[W] Qs[W] Qs/P F[mN] front v[m/s]")
    print(head, file=out)
    for d in _frames(folder):
        fs = front_of_frame(d, dx=c["dx"], support=c["support"], r_spot=c["r_spot"], h_ev0=c["h_ev0"],
                            H_v=c["H_v"], m_v=c["m_v"], factor=c["factor"], tip=tip, axes=c["axes"])
        if prev is not None and fs.tip.n and prev.tip.n and fs.t > prev.t:
            fs.front_speed = (prev.tip.z_min - fs.tip.z_min) / (fs.t - prev.t)
        prev = fs
        rows.append(fs)
        for name in SETS:
            s = getattr(fs, name)
            ratio = s.Qs_W / s.P_W if s.P_W > 0 else math.nan
            line = (f"{fs.t * 1e3:5.3f} {name:4s} {s.n:3d} {s.T_mean:5.0f} {s.T_max:5.0f} {s.Ts_mean:6.0f} "
                    f"{s.frac_recoil:5.2f} {s.frac_evap:5.2f} {s.F_N * 1e3:6.2f} {s.Fz_N * 1e3:6.2f} "
                    f"{s.Qs_W:6.1f} {s.P_W:6.1f} {ratio:5.3f} {s.dh_ev_kJkg:7.0f} {s.t_ev_s * 1e6:6.1f} "
                    f"{s.v_mean:5.2f} {s.v_max:5.2f} {s.vz_mean:5.2f} {s.z_min * 1e6:6.0f}")
            if name == "beam":
                pr = fs.Qs_total_W / fs.P_total_W if fs.P_total_W > 0 else math.nan
                line += (f" | {fs.P_total_W:6.1f} {fs.Qs_total_W:6.1f} {pr:5.3f} {fs.F_total_N * 1e3:6.2f} "
                         f"{fs.front_speed:5.2f}")
            print(line, file=out)
    return rows


EVAL_COLS = ("t", "dt", "steps", "n_real", "n_sources", "F_N", "Fz_N", "Qs_W", "P_W", "n_plateau")
SOURCE_COLS = ("t", "x", "y", "z", "q_s_W", "F_N", "T_s_K", "m_kg", "dh_Wkg", "q_source_Wkg")


def read_hook(log_dir):
    """(evals (k, 10), sources (s, 10)) float64 of ``benchmarks/front_hook/sitecustomize.py``'s
    files in log_dir (columns ``EVAL_COLS``, ``SOURCE_COLS``; the server process's files)."""
    log_dir = Path(log_dir)
    ev = [np.fromfile(f, dtype=np.float64) for f in sorted(log_dir.glob("evals.*.f64"))]
    sr = [np.fromfile(f, dtype=np.float64) for f in sorted(log_dir.glob("sources.*.f64"))]
    ev = np.concatenate(ev) if ev else np.zeros(0)
    sr = np.concatenate(sr) if sr else np.zeros(0)
    ne, ns = len(EVAL_COLS), len(SOURCE_COLS)
    ev = ev[: ev.size // ne * ne].reshape(-1, ne)
    sr = sr[: sr.size // ns * ns].reshape(-1, ns)
    # a run still going: the two files are flushed apart; keep the evaluations whose sources are in
    cum = np.cumsum(ev[:, 4].astype(np.int64))
    k = int(np.searchsorted(cum, sr.shape[0], side="right"))
    return ev[:k], sr[: int(cum[k - 1]) if k else 0]


def step_series(evals):
    """One row per step (the step's last evaluation) and its duration w (s): w_k = t_{k+1} − t_k
    (the last step: its dt). Returns (rows (k, 10), w (k,))."""
    if evals.shape[0] == 0:
        return evals, np.zeros(0)
    steps = evals[:, 2]
    last = np.flatnonzero(np.r_[steps[1:] != steps[:-1], True])
    rows = evals[last]
    t = rows[:, 0]
    w = np.r_[np.diff(t), rows[-1, 1]]
    keep = w > 0
    return rows[keep], w[keep]


def time_means(evals, bins, factor=4):
    """Time means over each bin [t0, t1) s of the per-step series (full body × factor):
    dict of arrays F_N, Fz_N, Qs_W, P_W, Qs/P (ratio of the means), n_sources, f_any (the
    fraction of time with at least one evaporating particle), n_plateau."""
    rows, w = step_series(evals)
    out = {k: [] for k in ("t0", "t1", "F_N", "Fz_N", "Qs_W", "P_W", "Qs_over_P", "n_sources", "f_any",
                           "n_plateau", "steps")}
    for t0, t1 in zip(bins[:-1], bins[1:]):
        sel = (rows[:, 0] >= t0) & (rows[:, 0] < t1)
        ww = w[sel]
        W = ww.sum()
        mean = (lambda c: float(np.sum(rows[sel, c] * ww) / W)) if W > 0 else (lambda c: math.nan)
        out["t0"].append(t0)
        out["t1"].append(t1)
        out["F_N"].append(mean(5) * factor)
        out["Fz_N"].append(mean(6) * factor)
        out["Qs_W"].append(mean(7) * factor)
        out["P_W"].append(mean(8) * factor)
        out["Qs_over_P"].append(out["Qs_W"][-1] / out["P_W"][-1] if W > 0 and out["P_W"][-1] > 0 else math.nan)
        out["n_sources"].append(mean(4))
        out["f_any"].append(float(np.sum(ww[rows[sel, 4] > 0]) / W) if W > 0 else math.nan)
        out["n_plateau"].append(mean(9))
        out["steps"].append(int(sel.sum()))
    return {k: np.asarray(v) for k, v in out.items()}


def source_events(evals, sources, dx, link=0.5):
    """Evaporation events: a source (a particle with F_i > 0) followed from step to step, linked
    to a source of the previous step within ``link`` dx of where that one moved (x + v dt is not
    recorded: the position alone, so a particle moving faster than link dx per step starts a new
    event). Per event: duration (s, the summed durations of its steps), impulse ∫F dt (N s),
    evaporated energy ∫Q_s dt (J), number of steps, start (x, y, z), distance travelled (m).
    Quarter-plate values (one particle each). Returns a dict of arrays."""
    rows, w = step_series(evals)
    if sources.shape[0] == 0 or rows.shape[0] == 0:
        return {k: np.zeros(0) for k in ("t0", "duration", "impulse", "energy", "steps", "z0", "r0", "travel", "dz")}
    t_rows = rows[:, 0]
    # sources of the step's last evaluation only (the hook writes them for every evaluation)
    # the hook writes n_sources rows per evaluation, in order: each row's evaluation
    owner = np.repeat(np.arange(evals.shape[0]), evals[:, 4].astype(np.int64))
    if owner.size != sources.shape[0]:
        raise ValueError(f"hook records disagree: {owner.size} sources announced, {sources.shape[0]} read")
    last_eval = np.r_[evals[1:, 2] != evals[:-1, 2], True]
    src = sources[last_eval[owner]]
    w_of_t = dict(zip(t_rows.tolist(), w.tolist()))
    events, open_ = [], []
    times = np.unique(src[:, 0])
    for t in times:
        cur = src[src[:, 0] == t]
        wt = w_of_t.get(t, 0.0)
        nxt = []
        used = set()
        for row in cur:
            best, bd = None, link * dx
            for k, e in enumerate(open_):
                if k in used:
                    continue
                dd = float(np.linalg.norm(row[1:4] - e["last"]))
                if dd < bd:
                    best, bd = k, dd
            if best is None:
                e = {"t0": t, "start": row[1:4].copy(), "last": row[1:4].copy(), "duration": 0.0, "impulse": 0.0,
                     "energy": 0.0, "steps": 0}
            else:
                used.add(best)
                e = open_[best]
            e["duration"] += wt
            e["impulse"] += row[5] * wt
            e["energy"] += row[4] * wt
            e["steps"] += 1
            e["last"] = row[1:4].copy()
            nxt.append(e)
        events += [e for k, e in enumerate(open_) if k not in used]
        open_ = nxt
    events += open_
    events.sort(key=lambda e: e["t0"])
    return {"t0": np.array([e["t0"] for e in events]),
            "duration": np.array([e["duration"] for e in events]),
            "impulse": np.array([e["impulse"] for e in events]),
            "energy": np.array([e["energy"] for e in events]),
            "steps": np.array([e["steps"] for e in events]),
            "z0": np.array([e["start"][2] for e in events]),
            "r0": np.array([math.hypot(e["start"][0], e["start"][1]) for e in events]),
            "travel": np.array([float(np.linalg.norm(e["last"] - e["start"])) for e in events]),
            "dz": np.array([e["last"][2] - e["start"][2] for e in events])}


def read_column(log_dir):
    """(k, 14) float64 of the hook's axis-column records (``COLUMN_COLS`` of
    ``benchmarks/front_hook/sitecustomize.py``), the last evaluation of each step only."""
    files = sorted(Path(log_dir).glob("column.*.f64"))
    if not files:
        return np.zeros((0, 14))
    c = np.concatenate([np.fromfile(f, dtype=np.float64) for f in files])
    c = c[: c.size // 14 * 14].reshape(-1, 14)
    qf = sorted(Path(log_dir).glob("column_q.*.f64"))
    if qf:   # q_source and dh of the same three particles, row for row: appended as columns 14-19
        q = np.concatenate([np.fromfile(f, dtype=np.float64) for f in qf])
        q = q[: q.size // 8 * 8].reshape(-1, 8)
        k = min(q.shape[0], c.shape[0])
        c = np.hstack([c[:k], q[:k, 2:]])
    return c[np.r_[c[1:, 1] != c[:-1, 1], True]] if c.shape[0] else c


def column_layers(col, dx, h_ev0):
    """The axis column's layers, one per change of its highest particle: whenever the highest
    z drops by more than dx/2 from one step to the next, the particle that was highest left
    (it was taken away, or it moved down past the next). Per layer: t (s), layers dropped
    (round(Δz/dx)), the leaving particle's last h − h_ev0 (J/kg), phase and v_z (m/s), and
    the new highest particle's h − h_ev0 and phase at that step (its state when uncovered).
    Returns a dict of arrays."""
    out = {k: [] for k in ("t", "dropped", "left_dh", "left_phase", "left_vz", "new_dh", "new_phase", "new_z")}
    for k in range(1, col.shape[0]):
        z0, z1 = col[k - 1, 2], col[k, 2]
        if np.isfinite(z0) and np.isfinite(z1) and z0 - z1 > 0.5 * dx:
            out["t"].append(col[k, 0])
            out["dropped"].append(round((z0 - z1) / dx))
            out["left_dh"].append(col[k - 1, 3] - h_ev0)
            out["left_phase"].append(col[k - 1, 4])
            out["left_vz"].append(col[k - 1, 5])
            out["new_dh"].append(col[k, 3] - h_ev0)
            out["new_phase"].append(col[k, 4])
            out["new_z"].append(col[k, 2])
    # each uncovered particle's life as the column's top: heating to h_ev0, then evaporating
    out["t_heat"], out["t_evap"], out["heat_rate"], out["q_heat"], out["dh_heat"] = [], [], [], [], []
    drops = list(out["t"])
    for k, t_up in enumerate(drops):
        t_next = drops[k + 1] if k + 1 < len(drops) else math.inf
        seg = col[(col[:, 0] >= t_up) & (col[:, 0] < t_next)]
        hot = np.flatnonzero(seg[:, 3] >= h_ev0)
        if hot.size and math.isfinite(t_next):
            t_ev = seg[hot[0], 0]
            out["t_heat"].append(t_ev - t_up)
            out["t_evap"].append(t_next - t_ev)
            out["heat_rate"].append(-out["new_dh"][k] / (t_ev - t_up) if t_ev > t_up else math.nan)
            if col.shape[1] > 14 and hot[0] > 0:   # mean laser source and heating rate while it heats
                heat = seg[: hot[0]]
                w = np.diff(seg[: hot[0] + 1, 0])
                out["q_heat"].append(float(np.sum(heat[:, 14] * w) / np.sum(w)))
                out["dh_heat"].append(float(np.sum(heat[:, 15] * w) / np.sum(w)))
            else:
                out["q_heat"].append(math.nan)
                out["dh_heat"].append(math.nan)
        else:
            out["q_heat"].append(math.nan)
            out["dh_heat"].append(math.nan)
            out["t_heat"].append(math.nan)
            out["t_evap"].append(math.nan)
            out["heat_rate"].append(math.nan)
    return {k: np.asarray(v) for k, v in out.items()}


def report_steps(folder, log_dir, *, bin_s=5e-5, events_table=False, until=None, out=sys.stdout) -> dict:
    """Print the per-step recoil records of a hooked run as time means per bin."""
    folder = Path(folder)
    c = run_constants(folder)
    evals, sources = read_hook(log_dir)
    if until is not None and evals.shape[0]:
        owner = np.repeat(np.arange(evals.shape[0]), evals[:, 4].astype(np.int64))
        keep = evals[:, 0] <= until
        sources = sources[keep[owner]]
        evals = evals[keep]
    if evals.shape[0] == 0:
        print(f"{log_dir}: no records", file=out)
        return {}
    t_end = float(evals[:, 0].max())
    bins = np.arange(0.0, t_end + bin_s, bin_s)
    m = time_means(evals, bins, c["factor"])
    tot = time_means(evals, np.array([0.0, t_end + 1e-12]), c["factor"])
    if sources.shape[0]:   # the last evaluation of each step, as step_series takes
        owner = np.repeat(np.arange(evals.shape[0]), evals[:, 4].astype(np.int64))
        all_sources = sources
        sources = sources[np.r_[evals[1:, 2] != evals[:-1, 2], True][owner]]
    print(f"{folder}  dx = {c['dx'] * 1e6:.0f} µm: per-step recoil records, time means (full body)", file=out)
    print("t [ms]        steps  F[mN]  Fz[mN]  Qs[W]   P[W]  Qs/P  sources  f_any  plateau", file=out)
    for k in range(m["t0"].size):
        print(f"{m['t0'][k] * 1e3:5.3f}-{m['t1'][k] * 1e3:5.3f} {m['steps'][k]:6d} {m['F_N'][k] * 1e3:6.2f} "
              f"{m['Fz_N'][k] * 1e3:6.2f} {m['Qs_W'][k]:6.1f} {m['P_W'][k]:6.1f} {m['Qs_over_P'][k]:5.3f} "
              f"{m['n_sources'][k]:7.2f} {m['f_any'][k]:6.3f} {m['n_plateau'][k]:7.1f}", file=out)
    print(f"all          {int(tot['steps'][0]):6d} {tot['F_N'][0] * 1e3:6.2f} {tot['Fz_N'][0] * 1e3:6.2f} "
          f"{tot['Qs_W'][0]:6.1f} {tot['P_W'][0]:6.1f} {tot['Qs_over_P'][0]:5.3f} {tot['n_sources'][0]:7.2f} "
          f"{tot['f_any'][0]:6.3f} {tot['n_plateau'][0]:7.1f}", file=out)
    res = {"bins": {k: v.tolist() for k, v in m.items()}, "all": {k: float(v[0]) for k, v in tot.items()}}
    col = read_column(log_dir)
    if until is not None and col.shape[0]:
        col = col[col[:, 0] <= until]
    if col.shape[0]:
        lay = column_layers(col, c["dx"], c["h_ev0"])
        res["layers"] = {k: v.tolist() for k, v in lay.items()}
        print("axis column: t[us] dropped | leaving particle h-hev0[kJ/kg] phase vz[m/s] | "
              "uncovered particle h-hev0[kJ/kg] phase | then to h_ev0 [us], mean dh/dt [W/kg], "
              "evaporating until it leaves [us] | its z [um], net intensity m dh/dt / dx^2 = rho0 dx dh/dt "
              "[W/m^2] (rho0 from the scene: a solid particle's mass is rho0 dx^3) | with the q_source "
              "records: laser rho0 dx <q_source> and recorded rho0 dx <dh> while it heats [W/m^2]", file=out)
        rho0 = c["rho0"]
        for k in range(lay["t"].size):
            print(f"  {lay['t'][k] * 1e6:7.1f} {int(lay['dropped'][k]):2d} | {lay['left_dh'][k] * 1e-3:7.0f} "
                  f"{int(lay['left_phase'][k])} {lay['left_vz'][k]:6.2f} | {lay['new_dh'][k] * 1e-3:7.0f} "
                  f"{int(lay['new_phase'][k])} | {lay['t_heat'][k] * 1e6:5.1f} {lay['heat_rate'][k]:9.3g} "
                  f"{lay['t_evap'][k] * 1e6:5.1f} | {lay['new_z'][k] * 1e6:6.0f} "
                  f"{rho0 * c['dx'] * lay['heat_rate'][k]:9.3g} | {rho0 * c['dx'] * lay['q_heat'][k]:9.3g} "
                  f"{rho0 * c['dx'] * lay['dh_heat'][k]:9.3g}", file=out)
    if sources.shape[0]:
        Ts, F, q = sources[:, 6], sources[:, 5], sources[:, 4]
        A = c["dx"] ** 2
        ps = F / A
        print(f"source evaluations {sources.shape[0]}: T_s median {np.median(Ts):.0f} K (max {Ts.max():.0f}), "
              f"p_s median {np.median(ps) * 1e-6:.2f} MPa, F_i median {np.median(F) * 1e3:.3f} mN, "
              f"Q_s,i median {np.median(q):.1f} W, q_source/dh median {np.median(sources[:, 9] / sources[:, 8]):.2f}",
              file=out)
        ev = source_events(evals, all_sources, c["dx"])
        if ev["duration"].size:
            print(f"events {ev['duration'].size}: duration median {np.median(ev['duration']) * 1e6:.2f} µs "
                  f"(mean {ev['duration'].mean() * 1e6:.2f}), steps median {np.median(ev['steps']):.0f}, "
                  f"impulse median {np.median(ev['impulse']) * 1e9:.2f} nN s (sum {ev['impulse'].sum() * 1e6:.3f} µN s), "
                  f"energy median {np.median(ev['energy']) * 1e6:.1f} µJ (sum {ev['energy'].sum() * 1e3:.3f} mJ), "
                  f"travel median {np.median(ev['travel']) * 1e6:.1f} µm, r0 median {np.median(ev['r0']) * 1e6:.0f} µm",
                  file=out)
            res["events"] = {k: v.tolist() for k, v in ev.items()}
            if events_table:
                print("event  t0[us]  dur[us]  steps  r0[um]  z0[um]  dz[um]  impulse[nNs]  energy[uJ]", file=out)
                for k in range(ev["t0"].size):
                    print(f"{k:5d} {ev['t0'][k] * 1e6:7.1f} {ev['duration'][k] * 1e6:7.2f} {int(ev['steps'][k]):6d} "
                          f"{ev['r0'][k] * 1e6:6.0f} {ev['z0'][k] * 1e6:7.0f} {ev['dz'][k] * 1e6:7.1f} "
                          f"{ev['impulse'][k] * 1e9:12.2f} {ev['energy'][k] * 1e6:10.1f}", file=out)
            ax = ev["r0"] < 1.2 * c["dx"]   # the axis column's particle (0.71 dx off the axis; the next 1.58 dx)
            if ax.sum() >= 2:
                t0, dur, z0 = ev["t0"][ax], ev["duration"][ax], ev["z0"][ax]
                gaps = t0[1:] - (t0[:-1] + dur[:-1])
                layers = (z0[0] - z0[-1]) / c["dx"]
                cycle = (t0[-1] - t0[1]) / ((z0[1] - z0[-1]) / c["dx"]) if z0[1] - z0[-1] > 0.5 * c["dx"] else math.nan
                print(f"axis events {int(ax.sum())} over {layers:.1f} layers; from the second on "
                      f"{(t0[-1] - t0[1]) * 1e6:.1f} µs for {(z0[1] - z0[-1]) / c['dx']:.1f} layers: "
                      f"{cycle * 1e6:.1f} µs per layer; durations [µs] "
                      + " ".join(f"{d * 1e6:.1f}" for d in dur) + "; gaps (start − previous end) [µs] "
                      + " ".join(f"{g * 1e6:.1f}" for g in gaps), file=out)
                res["axis"] = {"t0": t0.tolist(), "duration": dur.tolist(), "z0": z0.tolist(),
                               "gaps": gaps.tolist(), "cycle_s": cycle}
        res["sources"] = {"n": int(sources.shape[0]), "T_s_median": float(np.median(Ts)),
                          "p_s_median_Pa": float(np.median(ps)), "F_i_median_N": float(np.median(F)),
                          "Q_i_median_W": float(np.median(q))}
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+")
    ap.add_argument("--tip", type=float, default=2.0, help="tip set height above the deepest, in dx")
    ap.add_argument("--json", help="write every frame's numbers here")
    ap.add_argument("--steps", action="store_true",
                    help="also the per-step records of benchmarks/front_hook in DIR_log (or --log)")
    ap.add_argument("--log", action="append", help="the hook's folder for each DIR (default DIR/front_log)")
    ap.add_argument("--bin", type=float, default=5e-5, help="time bin of --steps, s")
    ap.add_argument("--no-frames", action="store_true", help="skip the frame table")
    ap.add_argument("--events", action="store_true", help="with --steps: one line per evaporation event")
    ap.add_argument("--until", type=float, help="with --steps: the records up to this time only, s")
    a = ap.parse_args(argv)
    dump = {}
    for k, f in enumerate(a.folders):
        entry = {}
        if not a.no_frames:
            entry["frames"] = [asdict(r) for r in report(f, tip=a.tip)]
        if a.steps:
            log = a.log[k] if a.log else Path(str(f).rstrip("/") + "_log")
            entry["steps"] = report_steps(f, log, bin_s=a.bin, events_table=a.events, until=a.until)
        dump[str(f)] = entry
    if a.json:
        Path(a.json).write_text(json.dumps(dump, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
