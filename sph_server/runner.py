"""Run a scene: SPH alone, or co-simulated with the ray tracer (paper §4, Fig. 2).

A scene without ``[laser]`` runs the SPH solver alone (``sph_server.output.run_scene``); no
client is needed. A scene with ``[laser]`` runs the exchange loop, every
``coupling.exchange_interval_s`` of simulated time (default 0.1 ms as in the paper):

1. surface detection near the beam (cover vector + scan cone, eqs. 11–12);
2. surface reconstruction (the paper's 2D Delaunay lifted in z, or marching cubes of the
   colour function, which keeps undercuts); per-triangle temperature;
3. the surface (binary STL + temperatures + beam state) goes to the client, the absorbed
   intensity per triangle comes back (``sph_server.coupling.ExchangeServer``);
4. heat sources (eqs. 8–10): W/kg per particle, held for the interval;
5. SPH steps to the next exchange time, with phase change, evaporation and recoil after /
   inside every step.

The energy book of ``summary.json``: ``laser_J`` (P·t), ``absorbed_J`` (what the tracer
absorbed), ``escaped_J`` / ``lost_J`` (the tracer's), ``source_lost_J`` (absorbed power that
found no particle or was below the threshold), ``deposited_J`` (Σ over steps of dt Σ m q over
the particles that received it), ``enthalpy_gain_J``, ``evaporated_J`` and
``residual_rel = (enthalpy_gain + evaporated − deposited) / deposited``. The SPH side conserves
energy exactly, so the residual is round-off unless something is wrong.

With ``[domain] symmetry`` (planes x = 0 / y = 0 through the beam axis) the SPH side holds
the part x > 0 (and y > 0) of the body, with mirrored ghosts at the planes
(``sph_server.symmetry``). The ray tracer still sees the whole body: the surface particles
and their mirror images are reconstructed together, so the mesh it traces is the full
surface and its absorbed power is the full body's. The tracer's per-triangle intensities are
deposited (eqs. 8–10) on the simulated particles and all their mirror images, and each
simulated particle takes the mean of its images' shares — the symmetric part of the
Monte-Carlo tally, with 1/M of the full body's power (M = 2 per plane). Every energy and mass
of ``summary.json`` is the full body's (the simulated part's times M); particle counts are
the simulated part's (``summary["symmetry"]`` says so).

A run is a pure function of its scene file (and seeds): it writes only into its output folder.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit

from sph_server import particles as P
from sph_server.ejection import EjectionLimit
from sph_server.heat_sources import deposit, triangle_centroids_areas
from sph_server.keyhole_measures import axial_depth, measure_keyhole
from sph_server.output import (CHECKPOINT_NAME, RunFolder, WallClock, _atomic_write_text, frame_fields,
                               resume_state, run_scene, scene_identity, write_checkpoint,
                               write_resolved_scene, write_vtu, write_pvd)
from sph_server.phase_change import HeatingLimit, PhaseChangeStep
from sph_server.scene import load_scene
from sph_server.simulation import Simulation
from sph_server.surface_detection import detect_surface
from sph_server.surface_reconstruction import reconstruct_delaunay, reconstruct_marching_cubes
from sph_server.symmetry import full_body_images, multiplicity, plane_axes


def run(scene_path, out_dir, *, endpoint="tcp://127.0.0.1:5555", resume=False, force=False,
        checkpoint_wall_s=None, allow_remote=False, peer_timeout_s=30.0, client_wait_s=600.0,
        surface_timeout_s=300.0, on_listen=None, on_progress=None) -> dict:
    """Run ``scene_path`` into ``out_dir``; returns the summary (also ``summary.json``).

    ``resume`` continues the run of this scene in ``out_dir``, ``force`` replaces the run it
    holds (``sph_server.output.RunFolder``); ``checkpoint_wall_s`` overrides the scene's
    ``output.checkpoint_wall_s``."""
    scene = load_scene(scene_path)
    ph = scene.physics
    if scene.sections.get("laser") is None and not (ph.phase_change or ph.surface_tension):
        if on_listen is not None:
            on_listen(None, False)
        return run_scene(scene_path, out_dir, resume=resume, force=force,
                         checkpoint_wall_s=checkpoint_wall_s)
    from sph_server.coupling import ExchangeServer

    run_ = CoupledRun(scene, out_dir, resume=resume, force=force, checkpoint_wall_s=checkpoint_wall_s)
    server = None
    if run_.laser is not None:
        server = ExchangeServer(run_.welcome(), endpoint, allow_remote=allow_remote,
                                peer_timeout_s=peer_timeout_s, client_wait_s=client_wait_s,
                                surface_timeout_s=surface_timeout_s)
        if on_listen is not None:
            on_listen(server.address, True)
    elif on_listen is not None:
        on_listen(None, False)
    try:
        summary = run_.run(server, on_progress)
    finally:
        if server is not None:
            server.close({"steps": run_.sim.stats.steps, "sim_time_s": run_.sim.t})
    return summary


# ---------------------------------------------------------------------------------------------
def read_optics_csv(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A ``temperature_K,n,k`` table ('#' lines skipped) as three float64 arrays.

    The ray tracer interprets it (``raytracer_client.optics.OpticsTable``); the server only
    checks its shape and sends it in the welcome, so a user's table reaches every client.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"optics table {path} does not exist")
    lines = [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines or [h.strip() for h in lines[0].split(",")] != ["temperature_K", "n", "k"]:
        raise ValueError(f"{path}: the first line must be the header 'temperature_K,n,k'")
    try:
        rows = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]], dtype=np.float64)
    except ValueError:
        raise ValueError(f"{path}: every row must be three numbers") from None
    if rows.ndim != 2 or rows.shape[1] != 3 or len(rows) == 0 or not np.isfinite(rows).all():
        raise ValueError(f"{path}: needs at least one row of three finite numbers")
    return rows[:, 0].copy(), rows[:, 1].copy(), rows[:, 2].copy()


@dataclass
class EnergyBook:
    """Energies in J, accumulated over the run (see the module docstring)."""

    laser_J: float = 0.0
    absorbed_J: float = 0.0
    escaped_J: float = 0.0
    lost_J: float = 0.0
    source_lost_J: float = 0.0
    deposited_J: float = 0.0
    enthalpy_initial_J: float = 0.0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@njit(cache=True)
def _visible_from_above(x, idx, nbr_start, nbr_idx, r_xy, dz, out):
    """out[k] = no neighbour of particle idx[k] lies within r_xy horizontally and more than dz
    above it (x : (n, dim) m, vertical = last axis; CSR neighbour list)."""
    dim = x.shape[1]
    r2 = r_xy * r_xy
    for k in range(idx.shape[0]):
        i = idx[k]
        seen = True
        for q in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[q]
            if x[j, dim - 1] - x[i, dim - 1] <= dz:
                continue
            h2 = 0.0
            for d in range(dim - 1):
                dd = x[j, d] - x[i, d]
                h2 += dd * dd
            if h2 < r2:
                seen = False
                break
        out[k] = seen


def _choose_threads(n: int) -> None:
    """One numba thread below 20 000 particles: the parallel kernels' start-up costs more
    than they gain there (measured 2.7x slower on a loaded 2-core machine at 4000 particles)."""
    import numba

    numba.set_num_threads(1 if n < 20_000 else numba.config.NUMBA_NUM_THREADS)


def _total_enthalpy(sim) -> float:
    p = sim.particles
    return float(np.sum(p.m * p.h))


class CoupledRun:
    """The exchange loop of one scene with a laser (or phase change without a laser)."""

    def __init__(self, scene, out_dir, resume=False, *, force=False, checkpoint_wall_s=None):
        self.scene = scene
        self.out = Path(out_dir)
        # the folder is checked, and a checkpoint read, before anything in it changes
        self.folder = RunFolder(self.out, scene, resume=resume, force=force)
        resume = self.folder.resume_from is not None
        oc = scene.output
        self.wall_clock = WallClock(oc.checkpoint_wall_s if checkpoint_wall_s is None else checkpoint_wall_s)
        self.laser = scene.sections.get("laser")
        dom = scene.sections.get("domain")
        self.planes = tuple(dom.symmetry) if dom is not None else ()
        self.sym_axes = plane_axes(self.planes)
        #: copies of the simulated part in the full body (1 without symmetry planes)
        self.full_factor = multiplicity(self.planes)
        self.cfg = scene.sections.get("coupling")
        if self.cfg is None:
            from sph_server.scene import CouplingConfig

            self.cfg = CouplingConfig()
        self.wall0 = time.perf_counter()
        self.wall_before = 0.0
        self.book = EnergyBook()
        self.keyhole: list[dict] = []
        self.exchanges: list[dict] = []
        self.pvd: list = []
        self.frame_index = 0
        self.k = 0
        if resume:
            def build(state, meta):
                sim = Simulation.from_state(scene, state, meta["stats"])
                r = meta["runner"]
                self.k, self.frame_index = r["k"], r["frame_index"]
                self.book = EnergyBook(**r["book"])
                self.keyhole, self.exchanges = r["keyhole"], r["exchanges"]
                self.pvd = [tuple(e) for e in r["pvd"]]
                self.n_initial = r["particles_initial"]
                self.wall_before = r["wall_s"]
                return sim, r, r["evaporated"], r["z0"]

            self.sim, r, evap, evap_z0 = resume_state(self.folder.resume_from, scene, build)
        else:
            evap_z0 = None
            self.sim = Simulation.from_scene(scene)
            self.n_initial = self.sim.particles.n
            self.book.enthalpy_initial_J = _total_enthalpy(self.sim)
            evap = None
        self.folder.begin()
        (self.out / "frames").mkdir(parents=True, exist_ok=True)
        (self.out / "surfaces").mkdir(exist_ok=True)
        write_resolved_scene(self.out, scene)
        try:
            self._setup(scene, resume, evap, evap_z0, r if resume else None)
        except BaseException as exc:
            self.folder.finish("failed", f"{type(exc).__name__}: {exc}")
            raise

    def _setup(self, scene, resume, evap, evap_z0, r):
        """The physics terms and the beam geometry (after the folder is claimed)."""
        sim = self.sim
        _choose_threads(sim.particles.n)
        self.phase = PhaseChangeStep(sim) if scene.physics.phase_change else None
        if self.phase is not None and evap is not None:
            self.phase.evaporated_mass, self.phase.evaporated_energy, self.phase.evaporated_count = evap[:3]
        self.recoil = None
        if scene.physics.recoil:
            from sph_server.recoil import RecoilPressure

            self.recoil = RecoilPressure(sim.materials, sim.params_table,
                                         scene.physics.ambient_pressure,
                                         math.radians(self.cfg.cone_angle_deg), scene.physics.recoil_mode,
                                         area=scene.physics.recoil_area,
                                         spot_radius_m=(self.laser.spot_diameter_m / 2
                                                        if self.laser is not None else None))
            sim.register_term(self.recoil)
            self.recoil.after_step(sim)
            if resume:
                self.recoil.unconverged = int(r.get("recoil_unconverged", 0))
        if scene.physics.surface_tension:
            from sph_server.surface_tension import SurfaceTensionCSF

            sim.register_term(SurfaceTensionCSF.from_material(sim.materials[0],
                                                              marangoni=scene.physics.marangoni))
        if self.laser is not None or scene.physics.phase_change:
            sim.register_term(HeatingLimit(sim.params_table, scene.solver.heating_fraction,
                                           evaporation=(scene.physics.evaporation
                                                        if scene.physics.phase_change else "enthalpy")))

        self._geometry(evap_z0)
        self.ejection = None
        if scene.physics.fluid:
            lo, hi = self._box_bounds(all_boxes=True)
            self.ejection = EjectionLimit(lo, hi, margin=20 * sim.dx)
            if evap is not None and len(evap) > 3:
                self.ejection.ejected_mass, self.ejection.ejected_energy, self.ejection.ejected_count = evap[3:6]
        self.warnings: list[str] = []
        self._sources = None
        self._absorbed_W = 0.0
        self._surface_idx = np.zeros(0, dtype=np.int64)
        self._motion_listener = None
        sim.add_permute_listener(self._on_permute)

    # ------------------------------------------------------------------ geometry of the beam
    def _box_bounds(self, all_boxes=False):
        boxes = list(self.scene.boxes)
        if not all_boxes:
            boxes = [b for b in boxes if b.kind != "wall"] or boxes
        lo = np.min([b.lower for b in boxes], axis=0)
        hi = np.max([b.upper for b in boxes], axis=0)
        for a in self.sym_axes:  # the full body: the boxes and their mirror images
            lo[a] = -hi[a]
        return lo, hi

    def _geometry(self, z0=None):
        lo, hi = self._box_bounds()
        self.plate_lo, self.plate_hi = lo, hi
        if self.cfg.surface_z is not None:
            self.z0 = self.cfg.surface_z
        elif z0 is not None:
            self.z0 = z0  # from the checkpoint
        else:  # the top layer of particle centres: the flat surface the ray tracer first sees
            p = self.sim.particles
            movable = p.kind != P.KIND_WALL
            self.z0 = float(p.x[movable, -1].max()) if movable.any() else float(hi[-1])
        if self.laser is None:
            return
        L = self.laser
        self.beam_pos0 = np.array(L.position if L.position is not None
                                  else [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, self.z0 + 1e-3])
        self.beam_vel = np.array(L.velocity if L.velocity is not None else [0.0, 0.0, 0.0])
        self.spot_radius = L.spot_diameter_m / 2
        self.roi = self.cfg.region_radius_m or 1.5 * L.spot_diameter_m

    def beam_at(self, t) -> dict:
        L = self.laser
        b = {"position": (self.beam_pos0 + self.beam_vel * t).tolist(), "direction": [0.0, 0.0, -1.0],
             "power_W": L.power_W, "spot_diameter_m": L.spot_diameter_m, "profile": L.profile,
             "velocity": self.beam_vel.tolist(), "m2": L.m2, "wavelength_m": L.wavelength_m}
        if L.waist_z is not None:
            b["waist_z"] = L.waist_z
        return b

    def welcome(self) -> dict:
        """The session settings sent to every client (optics table or constant)."""
        L = self.laser
        w = {"scene": self.scene.name, "material": self.sim.materials[0].name if self.sim.materials else "",
             "beam": {"profile": L.profile},
             "tracer": {"n_rays": L.n_rays, "max_reflections": L.max_reflections, "seed": L.seed,
                        "reflection": L.reflection, "sampling": L.sampling}}
        if L.absorptivity is not None:
            w["optics"] = {"kind": "constant", "absorptivity": L.absorptivity}
            return w
        name = L.optics or getattr(self.sim.materials[0], "optics_table", "") or self.sim.materials[0].name
        w["optics"] = {"kind": "table", "name": Path(name).stem, "polarisation": L.polarisation}
        if name.lower().endswith(".csv"):  # a user table travels with the welcome
            path = Path(name)
            if not path.is_absolute() and self.scene.path:
                path = Path(self.scene.path).parent / path
            w["optics_T"], w["optics_n"], w["optics_k"] = read_optics_csv(path)
        return w

    # ------------------------------------------------------------------ surface
    def surface(self, t):
        """Detect and reconstruct the surface near the beam at time t.

        Returns (triangles (m,3,3) float64 m, tri_T (m,) K, n_surface_particles).
        """
        sim = self.sim
        p = sim.particles
        if (sim.nbr_start is None or sim.nbr_start.shape[0] != sim.with_ghosts().n + 1
                or (sim.ghosts is not None and sim.ghosts.n_real != p.n)):
            sim.refresh_neighbours()  # particles were deleted since the last step
        pa = sim.with_ghosts()  # the rows the neighbour list indexes (symmetry ghosts after p)
        bx, by = self.beam_at(t)["position"][:2]
        r2 = (p.x[:, 0] - bx) ** 2 + (p.x[:, 1] - by) ** 2
        # the plate's side faces are not the weld's surface: keep 2 dx away from them
        inner = np.all((p.x[:, :2] > self.plate_lo[:2] + 2 * sim.dx)
                       & (p.x[:, :2] < self.plate_hi[:2] - 2 * sim.dx), axis=1)
        # walls are candidates too: a keyhole drilled down to the plate's support must end on
        # it (rays reflect there, their absorbed power is booked lost), not open a hole
        cand = (r2 < self.roi ** 2) & inner
        # spatter: drops thrown clear of the plate are not its surface (a height field over
        # the keyhole mouth would tent over a drop and close the keyhole to the tracer)
        attached = self._attached()
        cand &= attached
        cand_all = np.zeros(pa.n, dtype=np.bool_)
        cand_all[: p.n] = cand
        is_surf, _ = detect_surface(pa.x, sim.nbr_start, sim.nbr_idx, sim.support,
                                    math.radians(self.cfg.cone_angle_deg), cand_all)
        idx = np.flatnonzero(is_surf[: p.n])
        self._surface_idx = idx  # what the trace is made of (coupling.exchange_trigger_dx)
        if self.cfg.reconstruction == "delaunay":
            # the paper's mesh is a height field z(x, y): a "surface" particle with matter right
            # above it (a melt particle caught in a gap of the solid lattice, which the cone test
            # calls surface) cannot be seen from above and would make a spike down to it
            keep = np.zeros(idx.size, dtype=np.bool_)
            _visible_from_above(pa.x, idx, sim.nbr_start, sim.nbr_idx, 0.75 * sim.dx, 0.5 * sim.dx, keep)
            idx = idx[keep]
            if idx.size < 3:
                return np.zeros((0, 3, 3)), np.zeros(0), int(idx.size)
            pts, pts_T = self._full_body(p.x[idx], p.T[idx])
            tri, tri_T = reconstruct_delaunay(pts, pts_T)
        else:
            sel = np.flatnonzero(cand | ((r2 < (self.roi + 3 * sim.h) ** 2) & attached))
            if sel.size == 0:
                return np.zeros((0, 3, 3)), np.zeros(0), 0
            lo = np.array([bx - self.roi, by - self.roi, p.x[sel, 2].min() - 2 * sim.h])
            hi = np.array([bx + self.roi, by + self.roi, p.x[sel, 2].max() + 2 * sim.h])
            vol = p.m[sel] / p.rho[sel]
            pts, vol, pts_T = self._full_body(p.x[sel], vol, p.T[sel])
            tri, tri_T = reconstruct_marching_cubes(pts, vol, pts_T, sim.h, sim.dx / 2, lo, hi,
                                                    kernel=sim.kernel)
        return np.asarray(tri, dtype=np.float64), np.asarray(tri_T, dtype=np.float64), int(idx.size)

    def _full_body(self, x, *values):
        """Points x (k, 3) of the simulated part and their mirror images (M k, 3), with each
        per-point array of ``values`` repeated alike; unchanged without symmetry planes."""
        if not self.sym_axes:
            return (x, *values)
        return (full_body_images(x, self.sym_axes),
                *(np.tile(v, self.full_factor) for v in values))

    def _deposit(self, cent, areas, intensity, q):
        """Heat sources (eqs. 8–10) into q (n,) W/kg; returns the full body's DepositResult.

        With symmetry planes the sources are deposited on the simulated particles and all
        their mirror images (the full body the tracer saw), and each simulated particle takes
        the mean of its M images' shares: its part of the symmetric body gets exactly 1/M of
        the power the full body receives."""
        sim, cfg = self.sim, self.cfg
        p = sim.particles
        can = (p.kind != P.KIND_WALL) & (p.heat_bc == P.HEAT_FREE)
        kw = dict(threshold=cfg.intensity_threshold, min_reach=cfg.min_reach_dx * sim.dx,
                  follow=self._follow_dir())
        if not self.sym_axes:
            return deposit(cent, areas, intensity, p.x, p.m, p.rho, can, q, **kw)
        rows = np.flatnonzero(can)
        M = self.full_factor
        x_img, m_img, rho_img = self._full_body(p.x[rows], p.m[rows], p.rho[rows])
        q_img = np.zeros(M * rows.size)
        dep = deposit(cent, areas, intensity, x_img, m_img, rho_img,
                      np.ones(M * rows.size, dtype=np.bool_), q_img, **kw)
        q[:] = 0.0
        q[rows] = q_img.reshape(M, rows.size).sum(axis=0) / M
        return dep

    def _attached(self):
        """(n,) bool: particles connected to the plate through the neighbour list.

        The connected components of the neighbour graph (pairs closer than 2h + skin); the
        plate is the largest one (it holds the walls and the bulk), every other component is
        a drop thrown clear of it."""
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import connected_components

        sim = self.sim
        n = sim.particles.n
        n_rows = sim.with_ghosts().n  # symmetry ghosts join the simulated part across a plane
        g = csr_matrix((np.ones(sim.nbr_idx.shape[0], dtype=np.int8), sim.nbr_idx, sim.nbr_start),
                       shape=(n_rows, n_rows))
        n_comp, labels = connected_components(g, directed=False)
        if n_comp == 1:
            return np.ones(n, dtype=np.bool_)
        return (labels == np.argmax(np.bincount(labels)))[:n]

    # ------------------------------------------------------------------ the loop
    def run(self, server, on_progress=None) -> dict:
        """Exchange and step to the end time; ``run.json`` says ``done`` or ``failed``."""
        try:
            summary = self._run(server, on_progress)
        except BaseException as exc:
            self.folder.finish("failed", f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__)
            raise
        self.folder.finish("done")
        return summary

    def _run(self, server, on_progress=None) -> dict:
        from protocol.stl import encode_stl

        sim, scene, cfg = self.sim, self.scene, self.cfg
        end = scene.end_time
        interval = cfg.exchange_interval_s
        n_ex = max(1, int(math.ceil(end / interval - 1e-9)))
        trigger = cfg.exchange_trigger_dx

        def more():
            # fixed intervals: the exchange count; a moving-surface trigger: the time left
            return self.k < n_ex if trigger is None else sim.t < end * (1.0 - 1e-12)

        oc = scene.output
        if self.k == 0 and self.frame_index == 0:
            self._frame()
        if self.keyhole and self.keyhole[-1].get("final") and more():
            self.keyhole.pop()  # a resumed run goes on past its old end: that surface is re-measured
        while more():
            k = self.k
            if trigger is None:
                t_k = k * interval
                t_next = min((k + 1) * interval, end)
            else:  # exchanges at the surface's pace, exchange_interval_s apart at most
                t_k = sim.t
                t_next = min(t_k + interval, end)
            q = np.zeros(sim.particles.n)
            rec = {"step": k, "t": t_k}
            if self.laser is not None:
                tri, tri_T, n_surf = self.surface(t_k)
                stl = encode_stl(tri)
                (self.out / "surfaces" / f"surface_{k:04d}.stl").write_bytes(stl)
                beam = self.beam_at(t_k)
                res = server.exchange(k, t_k, stl, np.maximum(tri_T, 0.0), beam)
                cent, areas = triangle_centroids_areas(tri)
                dep = self._deposit(cent, areas, res.intensity.astype(np.float64), q)
                # what the sources carry; the per-step shortfall is booked in _advance
                self._absorbed_W = dep.deposited_W + dep.lost_W + dep.below_threshold_W
                self.keyhole.append(self._measure(tri, beam, t_k))
                self._sources = (cent, areas, res.intensity.astype(np.float64))
                rec.update({"triangles": int(len(tri)), "surface_particles": n_surf,
                            "incident_W": res.incident_W, "absorbed_W": res.absorbed_W,
                            "deposited_W": dep.deposited_W, "followed_W": dep.followed_W,
                            "trace_s": res.trace_s,
                            "exchange_wait_s": res.wait_s})
            sim.set_heat_source(q)
            steps0 = sim.stats.steps
            moved = None
            if trigger is not None and self.laser is not None:
                moved = self._surface_motion(trigger * sim.dx)
            self._advance(t_next, stop=moved)
            rec["sph_steps"] = sim.stats.steps - steps0
            if self.laser is not None:
                dt_ex = sim.t - t_k  # = t_next - t_k unless the surface's motion ended it early
                b = self.book
                b.laser_J += self.laser.power_W * dt_ex
                b.absorbed_J += res.absorbed_W * dt_ex
                b.escaped_J += res.escaped_W * dt_ex
                b.lost_J += res.lost_W * dt_ex
                if trigger is not None:
                    rec["triggered_by"] = "interval" if sim.t >= t_next else "surface"
            self.exchanges.append(rec)
            self.k += 1
            if oc.interval > 0 and sim.t >= self.frame_index * oc.interval - 1e-12 * end:
                self._frame()
            if ((oc.checkpoint_interval > 0 and self.k % max(1, round(oc.checkpoint_interval / interval)) == 0)
                    or (self.wall_clock.due() and more())):
                self._checkpoint()
            if on_progress is not None:
                on_progress(t=sim.t, t_end=end, steps=sim.stats.steps, exchange=self.k,
                            wall_s=self.wall_s(), particles=sim.particles.n)
        if self.laser is not None and (not self.keyhole or self.keyhole[-1]["t"] < sim.t - 1e-12 * end):
            self._measure_final()
        if oc.interval <= 0 or not self.pvd or self.pvd[-1][0] < sim.t:
            self._frame()
        self._checkpoint()
        summary = self.summary()
        _atomic_write_text(self.out / "summary.json", json.dumps(summary, indent=2))
        self._final_particles()
        try:
            from sph_server.plots import plot_run

            plot_run(self.out)
        except Exception as exc:  # a plot must never lose a finished run
            summary["stability"]["warnings"].append(f"plotting failed: {exc}")
            _atomic_write_text(self.out / "summary.json", json.dumps(summary, indent=2))
        return summary

    def _surface_motion(self, limit_m):
        """A stop test for :meth:`_advance`: True once the surface under the beam has moved by
        ``limit_m`` since this trace (``coupling.exchange_trigger_dx``).

        The surface is the particles the trace was made of (``self._surface_idx``) within the
        spot radius of the beam axis; its motion is their mean displacement plus the recession
        that evaporation has eaten into them, dx (1 − V/V_trace), a deleted one counting dx.
        Particles are followed through reordering and deletion (a permute listener)."""
        sim = self.sim
        p = sim.particles
        idx = self._surface_idx
        bx, by = self.beam_at(sim.t)["position"][:2]
        r2 = (p.x[idx, 0] - bx) ** 2 + (p.x[idx, 1] - by) ** 2
        idx = idx[r2 < self.spot_radius ** 2]
        if idx.size == 0:
            return None
        track = {"row": idx.copy(), "x": p.x[idx].copy(), "V": p.m[idx] / p.rho[idx],
                 "gone": 0}

        def follow(order):
            # new row r = old row order[r]: where did each tracked particle go?
            size = max(int(np.max(order, initial=-1)), int(np.max(track["row"], initial=-1))) + 1
            where = np.full(size, -1, dtype=np.int64)
            where[order] = np.arange(order.size)
            new = where[track["row"]]
            keep = new >= 0
            track["gone"] += int(np.count_nonzero(~keep))
            track["row"], track["x"], track["V"] = new[keep], track["x"][keep], track["V"][keep]

        self._motion_listener = follow
        dx = sim.dx
        n0 = idx.size

        def moved() -> bool:
            q = sim.particles
            rows = track["row"]
            d = np.linalg.norm(q.x[rows] - track["x"], axis=1)
            d += dx * np.clip(1.0 - (q.m[rows] / q.rho[rows]) / track["V"], 0.0, 1.0)
            return (float(d.sum()) + dx * track["gone"]) / n0 >= limit_m

        return moved

    def _on_permute(self, order):
        if self._motion_listener is not None:
            self._motion_listener(order)

    def _advance(self, t_next, stop=None):
        """SPH steps to t_next (or until ``stop()`` says the surface has moved enough)."""
        sim = self.sim
        builds = sim.stats.neighbour_builds
        while sim.t < t_next:
            dt = sim.step(t_limit=t_next)
            p = sim.particles
            if sim.heat_source_on:
                free = p.heat_bc == P.HEAT_FREE
                dep_W = self.full_factor * float(np.dot(p.m[free], p.q_source[free]))
                self.book.deposited_J += dt * dep_W
                # absorbed power that reached no particle in this step (below the threshold,
                # out of reach, or its receivers evaporated mid-interval): booked, not dropped
                self.book.source_lost_J += dt * max(self._absorbed_W - dep_W, 0.0)
            n_before = p.n
            if self.phase is not None:
                self.phase(sim)
            if self.ejection is not None:
                self.ejection(sim)
            if self._sources is not None and (p.n != n_before or (
                    self.cfg.source_follow == "beam" and sim.stats.neighbour_builds != builds)):
                self._redeposit()
            builds = sim.stats.neighbour_builds
            if self.recoil is not None:
                self.recoil.after_step(sim)
            if stop is not None and stop():
                break
        self._motion_listener = None

    def _measure(self, tri, beam, t) -> dict:
        """Keyhole depth along the axis, mouth radius, aspect ratio depth / spot radius."""
        dx = self.sim.dx
        axis = np.array(beam["position"][:2])
        km = measure_keyhole(tri, self.z0, axis, self.spot_radius, self.roi, dx) if len(tri) else None
        depth = max(axial_depth(tri, self.z0, axis, self.z0 + dx, probe_radius=0.5 * dx), 0.0)
        return {"t": t, "depth_m": depth, "radius_m": float(km.radius_m) if km else 0.0,
                "aspect_ratio": depth / self.spot_radius,
                "lowest_surface_m": float(km.depth_m) if km else 0.0}

    def _measure_final(self):
        """The surface at the end time (no exchange follows it): measured and written."""
        from protocol.stl import encode_stl

        t = self.sim.t
        tri, _, _ = self.surface(t)
        (self.out / "surfaces" / f"surface_{self.k:04d}_final.stl").write_bytes(encode_stl(tri))
        self.keyhole.append({**self._measure(tri, self.beam_at(t), t), "final": True})

    def _follow_dir(self):
        """The beam direction for ``coupling.source_follow = "beam"``, else None."""
        if self.cfg.source_follow != "beam":
            return None
        d = np.zeros(self.sim.dim)
        d[-1] = -1.0  # the beam points along -e_{dim-1} (runner.beam_at)
        return d

    def _redeposit(self):
        """Hand the interval's sources to the particles now in reach (eqs. 8–10 again).

        Called when particles were deleted (evaporated or ejected), so the sources still carry
        Σ I_s A_s instead of losing the deleted particles' share, and — with
        ``coupling.source_follow = "beam"`` — at every neighbour rebuild (the particles have
        moved by up to skin/2 since the last one): the sources stay where the ray tracer put
        them and heat the matter that is there now, following the beam to the first matter
        below when the recoil has pushed the old surface away."""
        sim = self.sim
        cent, areas, intensity = self._sources
        q = np.zeros(sim.particles.n)
        self._deposit(cent, areas, intensity, q)
        sim.set_heat_source(q)

    def wall_s(self) -> float:
        return self.wall_before + time.perf_counter() - self.wall0

    # ------------------------------------------------------------------ output
    def _extra_fields(self):
        extra = frame_fields(self.sim)
        if self.recoil is not None:
            extra.update({"p_recoil": self.recoil.p_recoil, "p_evap": self.recoil.p_evap,
                          "T_surface": self.recoil.T_surface})
        return extra or None

    def _frame(self):
        if not self.scene.output.vtk:
            self.frame_index += 1
            return
        name = f"particles_{self.frame_index:06d}.vtu"
        write_vtu(self.out / "frames" / name, self.sim.particles, self._extra_fields())
        self.pvd.append((self.sim.t, f"frames/{name}"))
        write_pvd(self.out / "particles.pvd", self.pvd)
        self.frame_index += 1

    def _checkpoint(self):
        ph = self.phase
        write_checkpoint(self.out / CHECKPOINT_NAME, self.sim, {
            "scene_name": self.scene.name, "scene_sha256": scene_identity(self.scene),
            "runner": {"k": self.k, "frame_index": self.frame_index, "book": self.book.as_dict(),
                       "keyhole": self.keyhole, "exchanges": self.exchanges, "pvd": self.pvd,
                       "particles_initial": self.n_initial, "wall_s": self.wall_s(), "z0": self.z0,
                       "recoil_unconverged": self.recoil.unconverged if self.recoil else 0,
                       "evaporated": ([ph.evaporated_mass, ph.evaporated_energy, ph.evaporated_count]
                                      if ph else [0.0, 0.0, 0])
                       + ([self.ejection.ejected_mass, self.ejection.ejected_energy, self.ejection.ejected_count]
                          if self.ejection else [0.0, 0.0, 0])}})
        self.wall_clock.reset()

    def _final_particles(self):
        p = self.sim.particles
        extra = {}
        if self.laser is not None:
            extra["beam_y"] = float(self.beam_at(self.sim.t)["position"][1])
        np.savez_compressed(self.out / "final_particles.npz", x=p.x, T=p.T, phase=p.phase,
                            n_transitions=p.n_transitions, kind=p.kind, t=self.sim.t,
                            dx=self.sim.dx, **extra)

    def summary(self) -> dict:
        sim, b = self.sim, self.book
        ph = self.phase
        M = self.full_factor  # simulated part -> full body (1 without symmetry planes)
        evap_J = M * ph.evaporated_energy if ph else 0.0
        ej = self.ejection
        ejected_J = M * ej.ejected_energy if ej else 0.0
        gain = M * (_total_enthalpy(sim) - b.enthalpy_initial_J)
        residual = ((gain + evap_J + ejected_J - b.deposited_J) / b.deposited_J
                    if b.deposited_J > 0 else None)
        st = sim.stats.as_dict()
        warnings = list(st["warnings"])
        if self.recoil is not None and getattr(self.recoil, "unconverged", 0):
            warnings.append(f"recoil: eq. 5 had no root for {self.recoil.unconverged} particle-steps")
        out = {
            "scene": self.scene.name,
            "sim_time_s": sim.t,
            "wall_time_s": self.wall_s(),
            "steps": st["steps"],
            "exchanges": len(self.exchanges),
            "particles_initial": self.n_initial,
            "particles_final": sim.particles.n,
            "particles_evaporated": ph.evaporated_count if ph else 0,
            "evaporated_mass_kg": M * ph.evaporated_mass if ph else 0.0,
            "particles_ejected": ej.ejected_count if ej else 0,
            "keyhole": self.keyhole,
            "energy": {**{k: v for k, v in b.as_dict().items() if k != "enthalpy_initial_J"},
                       "enthalpy_gain_J": gain, "evaporated_J": evap_J, "ejected_J": ejected_J,
                       "residual_rel": residual},
            "stability": {"smallest_dt": st["smallest_dt"], "rejected_steps": st["rejected_steps"],
                          "governing": st["governing"], "warnings": warnings,
                          **({"solid_substeps": st["solid_substeps"]}
                             if "solid_substeps" in st else {})},
            "exchange_log": self.exchanges,
            "resolution": {"dx_m": sim.dx, "h_m": sim.h},
        }
        if self.planes:
            out["symmetry"] = {"planes": list(self.planes), "full_body_factor": M,
                               "energies_and_masses": "full body (the simulated part x M)",
                               "particle_counts": "simulated part"}
        return out
