"""The melt film at a keyhole's wall and floor, set against the thermal layer it should resolve.

    python benchmarks/melt_film.py DIR [DIR ...]            # the final state of each run folder
    python benchmarks/melt_film.py --frames DIR [DIR ...]   # and every VTK frame of particles.pvd
    python benchmarks/melt_film.py --slab 100 --reach 250 --profile DIR   # options in µm

(docs/results.md, "The melt film at the drilling front", issue 11 item 5.) A drilling front
moving at v into a melt of diffusivity alpha_l = k_l / (rho_l c_l) carries a thermal layer of
thickness delta = alpha_l / v ahead of it (the steady 1-D advection-diffusion profile
T - T_inf ∝ exp(-v s / alpha) of a front moving at v, s the distance ahead of it; for a
keyhole front e.g. Semak & Matsunawa, J. Phys. D 30 (1997) 2541). The melt film between
the keyhole and the solid is of that order. A particle model resolves it only where delta
spans several spacings dx. For each run folder (written by ``keyhole run``) the tool prints:

* the liquid: the number N_l of matter particles with phase = liquid in the state, and the
  melt volume N_l dx^3 x (full-body factor, 4 on the quarter plate; nominal particle volume);
* the drilling speed from ``summary.json`` -> ``keyhole`` (records of t and the deepest
  surface ``lowest_surface_m``): the mean v = d(t_end)/t_end and the late v, the least-squares
  slope of d(t) over the run's second half; delta = alpha_l / v for both, in µm and in dx.
  alpha_l is the material's at the melting point, k_l(T_m) / (rho_l(T_m) c_l), the material
  found from the scene in ``run.json`` (its path, resolved as ``keyhole run`` resolves it);
* bulk matter: a matter particle with at least 4 others within 1.5 dx (one on a flat face of
  a cubic lattice has 13; a drop flying in the keyhole or lying on its wall has fewer);
* the floor film: in the column r < 1.5 dx about the beam axis, the topmost bulk particle is
  the keyhole's floor; its own vertical line (particles within 0.75 dx sideways) is cut into
  layers of height dx downward from it (the first centred on it), a layer is liquid where at
  least half its particles are, and the floor film is the number n of consecutive liquid
  layers from the top (n dx in µm);
* the front film: the drilling front is the deepest bulk particle within 300 µm of the axis
  with no matter above it (none at dz in (0.5, 3) dx within 0.5 dx sideways). It is found
  where the floor is not: off the axis where the keyhole bends, and below a liquid bridge or
  drop that closes the axial column. The front film counts liquid layers downward from it on
  its own line, as the floor film does; the thermal layer delta lies ahead of this front;
* the wall film, per slab of height ``--slab`` (default 100 µm) from z = 0 down to the front:
  r_hole = the smallest distance of a bulk particle from the axis in the slab; the shells
  r_hole + [(k - 1/2) dx, (k + 1/2) dx), k = 0, 1, ..., are liquid where at least half their
  particles are, and the film is the number of consecutive liquid shells from the wall (in dx
  and µm); t_V is the thickness from the liquid volume V_l (N dx^3) within ``--reach``
  (default 250 µm) of the wall: (phi/2) ((r_hole + t_V)^2 - r_hole^2) dz = V_l, phi the angle
  about the axis the simulated part spans (pi/2 on the quarter plate, 2 pi / full-body factor);
  the slab table is printed with ``--profile``, its mean film over the slabs always.

The beam axis is x = y = 0 (the quarter plate's symmetry planes; ``--axis X Y`` in m moves it).
A film of one layer says only that a particle at the wall is liquid: its thickness then is not
resolved, it is dx. Frames (``--frames``) are read from the VTK files of ``particles.pvd`` with
meshio; the depth at a frame's time is linear between the keyhole records around it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

KIND_MATTER = 0  # sph_server/base/particles.py
PHASE_LIQUID = 1
LINE = 0.75  # a particle's own vertical line: neighbours within LINE dx sideways
BULK_NEIGHBOURS = 4  # a particle on a flat face of a cubic lattice has 13 within 1.5 dx


@dataclass
class FilmState:
    """The melt film of one particle state (lengths in m)."""

    t: float
    dx: float
    n_liquid: int
    melt_volume: float  # m^3, full body
    floor_z: float | None  # the keyhole floor on the axis (z of the topmost matter in the column)
    floor_layers: int  # consecutive liquid layers under it
    slabs: list = field(default_factory=list)  # (z_mid, r_hole, layers, t_V, n_liquid_in_reach)
    front: tuple | None = None  # (x, y, z) of the deepest particle open above (the front)
    front_layers: int = 0  # consecutive liquid layers under it

    def mean_wall_layers(self) -> float | None:
        """The mean of the wall film in layers over the slabs (None where no slab)."""
        return float(np.mean([s[2] for s in self.slabs])) if self.slabs else None

    def mean_wall_tv(self) -> float | None:
        """The mean volume thickness t_V over the slabs, m."""
        return float(np.mean([s[3] for s in self.slabs])) if self.slabs else None


def consecutive_liquid(coord, liquid, start, width, n_max) -> int:
    """Consecutive layers [start + k w, start + (k+1) w), k = 0, 1, ..., in which at least half
    the particles are liquid, counted from k = 0 until the first layer that is not (or empty).

    coord : (n,) float64, m — the particles' distance from the wall/floor along the layering
    (growing away from it); liquid : (n,) bool; start, width : float, m; n_max : int."""
    k = np.floor((coord - start) / width).astype(np.int64)
    n = 0
    for layer in range(n_max):
        sel = k == layer
        if not sel.any() or 2 * np.count_nonzero(liquid[sel]) < np.count_nonzero(sel):
            break
        n += 1
    return n


def film_of_state(x, phase, kind, dx, t=0.0, *, full_factor=4, slab=100e-6, reach=250e-6,
                  axis=(0.0, 0.0), angle=math.pi / 2, z_top=0.0, z_bottom=None,
                  front_radius=300e-6) -> FilmState:
    """The melt film of one particle state.

    x : (n, 3) float64, m; phase, kind : (n,) int; dx : float, m (the particle spacing);
    full_factor : the full body over the simulated part; slab, reach : m; axis : (x, y) of the
    beam axis, m; angle : the angle about the axis the simulated part spans (pi/2 on a quarter
    plate); z_top : the plate's surface, m; z_bottom : the lowest z to look at (default: the
    lowest matter particle); front_radius : m, how far from the axis the front is looked for."""
    matter = kind == KIND_MATTER
    liquid = matter & (phase == PHASE_LIQUID)
    n_l = int(np.count_nonzero(liquid))
    r = np.hypot(x[:, 0] - axis[0], x[:, 1] - axis[1])
    z = x[:, 2]
    inside = matter & (z <= z_top + 1e-9)
    z_low = z[inside].min() if z_bottom is None and inside.any() else (z_bottom or 0.0)

    # bulk matter: at least BULK_NEIGHBOURS other matter particles within 1.5 dx (a drop
    # flying in the keyhole or sitting on its wall is not the wall)
    bulk = np.zeros(len(x), dtype=bool)
    idx = np.flatnonzero(inside)
    if len(idx):
        tree = cKDTree(x[idx])
        counts = np.array([len(c) - 1 for c in tree.query_ball_point(x[idx], 1.5 * dx)])
        bulk[idx] = counts >= BULK_NEIGHBOURS
    # the floor: the topmost bulk particle in the column r < 1.5 dx, then layers downward
    col = inside & (r < 1.5 * dx)
    floor_z, floor_layers = None, 0
    if (col & bulk).any():
        i = np.flatnonzero(col & bulk)[np.argmax(z[col & bulk])]
        floor_z = float(z[i])
        # the floor particle's own line (within 0.75 dx sideways); a layer is centred on
        # particles: the first spans floor_z +- dx/2
        line = inside & (np.hypot(x[:, 0] - x[i, 0], x[:, 1] - x[i, 1]) < LINE * dx) & (
            z <= floor_z + 0.5 * dx)
        floor_layers = consecutive_liquid(floor_z + 0.5 * dx - z[line], liquid[line], 0.0, dx,
                                          10**6)

    state = FilmState(t, dx, n_l, n_l * dx**3 * full_factor, floor_z, floor_layers)
    # the front: the deepest bulk particle within front_radius of the axis with no matter
    # above it (nothing at dz in (0.5, 3) dx within 0.5 dx sideways: on a rough, sloping
    # liquid floor a neighbour half a spacing up the slope is not above it), then layers downward
    # on its own line
    cand = np.flatnonzero(bulk & (r < front_radius))
    if len(cand):
        tree_all = cKDTree(x[inside])
        xin = x[inside]
        for i in cand[np.argsort(z[cand])]:
            near = xin[tree_all.query_ball_point(x[i], 3.0 * dx)]
            dz = near[:, 2] - z[i]
            side = np.hypot(near[:, 0] - x[i, 0], near[:, 1] - x[i, 1])
            if not np.any((dz > 0.5 * dx) & (side < 0.5 * dx)):
                state.front = (float(x[i, 0]), float(x[i, 1]), float(z[i]))
                c = inside & (np.hypot(x[:, 0] - x[i, 0], x[:, 1] - x[i, 1]) < LINE * dx) & (
                    z <= z[i] + 0.5 * dx)
                state.front_layers = consecutive_liquid(z[i] + 0.5 * dx - z[c], liquid[c], 0.0,
                                                        dx, 10**6)
                break
    if state.front is None:
        return state
    # the wall: slabs from the surface down to the front (not the front's own slab)
    z_hi = z_top
    while z_hi - slab >= max(state.front[2], z_low) - 1e-12:
        s = inside & (z <= z_hi) & (z > z_hi - slab)
        z_hi -= slab
        if not s.any():
            continue
        if not (s & bulk).any():
            continue
        r_hole = float(r[s & bulk].min())
        near = s & (r < r_hole + reach)
        layers = consecutive_liquid(r[near] - r_hole + 0.5 * dx, liquid[near], 0.0, dx, 10**6)
        v_l = np.count_nonzero(near & liquid) * dx**3
        # annulus of the simulated angle: (angle / 2) ((r_hole + t)^2 - r_hole^2) slab = v_l
        t_v = math.sqrt(r_hole**2 + 2.0 * v_l / (angle * slab)) - r_hole
        state.slabs.append((z_hi + 0.5 * slab, r_hole, layers, t_v,
                            int(np.count_nonzero(near & liquid))))
    return state


def drilling_speed(keyhole) -> tuple[float | None, float | None, float | None]:
    """(t_end s, mean speed m/s, late speed m/s) from the keyhole records (``summary.json`` ->
    ``keyhole``: dicts with ``t`` and ``lowest_surface_m``). Mean: d(t_end)/t_end; late: the
    least-squares slope of d(t) over t >= t_end/2 (None with fewer than 3 records there)."""
    rows = sorted(keyhole or [], key=lambda r: r["t"])
    if len(rows) < 2 or rows[-1]["t"] <= 0:
        return None, None, None
    t = np.array([r["t"] for r in rows])
    d = np.array([r["lowest_surface_m"] for r in rows])
    t_end = float(t[-1])
    late = t >= 0.5 * t_end
    v_late = float(np.polyfit(t[late], d[late], 1)[0]) if np.count_nonzero(late) >= 3 else None
    return t_end, float(d[-1] / t_end), v_late


def liquid_diffusivity(folder: Path) -> tuple[float | None, str]:
    """(alpha_l m^2/s, material name) at the melting point: k_l(T_m) / (rho_l(T_m) c_l), the
    material of the scene named in ``run.json`` (or ``scene_resolved.json``'s name)."""
    try:
        from sph_server.base.materials import load_material
        from sph_server.base.scene import load_scene
    except ImportError:
        return None, "?"
    ref = None
    run = folder / "run.json"
    if run.is_file():
        path = json.loads(run.read_text()).get("scene", {}).get("path")
        if path and Path(path).is_file():
            ref = load_scene(path).material_path()
    if ref is None and (folder / "scene_resolved.json").is_file():
        ref = json.loads((folder / "scene_resolved.json").read_text())["scene"].get("material")
    if ref is None:
        return None, "?"
    m = load_material(ref)
    return m.k_l / (m.rho_l * m.c_l), m.name


def _frames(folder: Path):
    """(t, x, phase, kind) of every frame of particles.pvd."""
    import meshio

    sets = ET.parse(folder / "particles.pvd").getroot().iter("DataSet")
    for t, f in sorted((float(d.get("timestep")), folder / d.get("file")) for d in sets):
        mesh = meshio.read(f)
        yield t, mesh.points, mesh.point_data["phase"], mesh.point_data["kind"]


def report(folder, *, frames=False, profile=False, slab=100e-6, reach=250e-6, axis=(0.0, 0.0),
           out=sys.stdout) -> dict:
    """Print the melt film of one run folder; return the final state's numbers by name."""
    folder = Path(folder)
    summary = json.loads((folder / "summary.json").read_text()) if (
        folder / "summary.json").is_file() else {}
    sym = summary.get("symmetry", {})
    factor = int(sym.get("full_body_factor", 1))
    angle = 2 * math.pi / factor
    f = np.load(folder / "final_particles.npz")
    dx = float(f["dx"])
    alpha, mat = liquid_diffusivity(folder)
    t_end, v_mean, v_late = drilling_speed(summary.get("keyhole"))
    states = []
    if frames and (folder / "particles.pvd").is_file():
        for t, x, ph, kd in _frames(folder):
            states.append(film_of_state(x, ph, kd, dx, t, full_factor=factor, slab=slab,
                                        reach=reach, axis=axis, angle=angle))
    else:
        states.append(film_of_state(f["x"], f["phase"], f["kind"], dx, float(f["t"]),
                                    full_factor=factor, slab=slab, reach=reach, axis=axis,
                                    angle=angle))
    print(f"{folder.name}  dx = {dx * 1e6:.0f} um, material {mat}"
          + (f", alpha_l = {alpha:.3g} m^2/s" if alpha else ""), file=out)
    res = {"dx_um": dx * 1e6, "alpha_l": alpha}
    if v_mean:
        d_end = v_mean * t_end
        line = (f"   deepest surface {d_end * 1e6:.0f} um at {t_end * 1e3:.3f} ms:"
                f" v mean {v_mean:.2f} m/s")
        res.update(depth_um=d_end * 1e6, v_mean=v_mean, v_late=v_late)
        if v_late:
            line += f", late {v_late:.2f} m/s"
        if alpha:
            dl = alpha / v_mean
            line += f"; delta = alpha_l/v = {dl * 1e6:.1f} um = {dl / dx:.2f} dx (mean v)"
            res["delta_um"] = dl * 1e6
            if v_late and v_late > 0:
                line += f", {alpha / v_late * 1e6:.1f} um (late v)"
                res["delta_late_um"] = alpha / v_late * 1e6
        print(line, file=out)
    for st in states:
        wl, tv = st.mean_wall_layers(), st.mean_wall_tv()
        floor = ("no floor" if st.floor_z is None else
                 f"floor z {st.floor_z * 1e6:.0f} um: film {st.floor_layers} layers = "
                 f"{st.floor_layers * dx * 1e6:.0f} um")
        wall = ("no wall slab" if wl is None else
                f"wall film (mean of {len(st.slabs)} slabs) {wl:.2f} dx = {wl * dx * 1e6:.0f} um,"
                f" t_V {tv * 1e6:.0f} um = {tv / dx:.2f} dx")
        front = ("no front" if st.front is None else
                 f"front z {st.front[2] * 1e6:.0f} um at r {math.hypot(*st.front[:2]) * 1e6:.0f}"
                 f" um: film {st.front_layers} layers = {st.front_layers * dx * 1e6:.0f} um")
        print(f"   t = {st.t * 1e3:.3f} ms: liquid {st.n_liquid} particles, melt volume "
              f"{st.melt_volume * 1e9:.4f} mm^3 (full body); {front}; {floor}; {wall}", file=out)
        if profile:
            for zm, rh, n, tv_s, nl in st.slabs:
                print(f"      z {zm * 1e6:6.0f} um  r_hole {rh * 1e6:4.0f} um  film {n} dx ="
                      f" {n * dx * 1e6:4.0f} um  t_V {tv_s * 1e6:5.1f} um  liquid within reach"
                      f" {nl}", file=out)
    last = states[-1]
    res.update(n_liquid=last.n_liquid, melt_mm3=last.melt_volume * 1e9,
               floor_layers=last.floor_layers, front_layers=last.front_layers,
               front_z_um=None if last.front is None else last.front[2] * 1e6,
               wall_layers=last.mean_wall_layers(),
               wall_tv_um=None if last.mean_wall_tv() is None else last.mean_wall_tv() * 1e6)
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="*")
    ap.add_argument("--frames", action="store_true", help="every frame of particles.pvd")
    ap.add_argument("--profile", action="store_true", help="the slab table")
    ap.add_argument("--slab", type=float, default=100.0, help="slab height, um")
    ap.add_argument("--reach", type=float, default=250.0, help="t_V's reach from the wall, um")
    ap.add_argument("--axis", type=float, nargs=2, default=(0.0, 0.0), help="beam axis x y, m")
    a = ap.parse_args(argv)
    if not a.folders:
        print(__doc__)
        return 2
    for folder in a.folders:
        report(folder, frames=a.frames, profile=a.profile, slab=a.slab * 1e-6,
               reach=a.reach * 1e-6, axis=tuple(a.axis))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
