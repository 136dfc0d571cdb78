"""The one run loop for every scene (paper §4, Fig. 2).

A run goes window by window to the scene's end time.  Each window is:

1. **begin** — with a laser, the surface near the beam goes to the ray tracer and its
   answer becomes the window's heat sources (``sph_server.run.surface``,
   :class:`~sph_server.terms.laser_heating.LaserHeating`); in an exchange window without a
   laser the held heat source is zero;
2. **steps** — :meth:`Simulation.advance` to the window's end: predict, every term's rates,
   correct, then every term's after-step (phase change, deletion, redeposit, booking);
3. **end** — the tracer's energies booked, frames and checkpoints when due, progress.

The windows are the scene's *exchange windows* (a scene with a laser, phase change or
surface tension: every ``coupling.exchange_interval_s``, or earlier when the surface moved
``coupling.exchange_trigger_dx``) or, for the other scenes, its *output windows* (to the
next frame or checkpoint time, with wall-clock checkpoints between steps).  Both write
frames, checkpoints, ``scene_resolved.json``, ``run.json`` and ``summary.json``
(``sph_server.run.summary``); a run with exchange windows also writes its surfaces,
``final_particles.npz`` and the plots.

A run is a pure function of its scene file (and seeds): it writes only into its output folder.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from sph_server.heat.heat_sources import triangle_centroids_areas
from sph_server.run.output import (CHECKPOINT_NAME, RunFolder, WallClock, _atomic_write_text,
                               frame_fields, resume_state, scene_identity, write_checkpoint,
                               write_pvd, write_resolved_scene, write_vtu)
from sph_server.run.beam import BeamPath, welcome
from sph_server.run.summary import exchange_summary, output_summary, total_enthalpy
from sph_server.run.surface import BeamSurface
from sph_server.solver.simulation import Simulation
from sph_server.base.symmetry import multiplicity, plane_axes
from sph_server.terms import coupled_scene
from sph_server.terms.laser_heating import EnergyBook


#: below this many particles a run takes one numba thread: the parallel kernels' start-up
#: costs more than they gain there (measured 2.7x slower on a loaded 2-core machine at 4000
#: particles)
THREADS_FROM = 20_000


def thread_count(n: int, max_threads: int, cpus: int, load_others: float) -> int:
    """Numba threads for a run of ``n`` particles: 1 below :data:`THREADS_FROM`; above it one
    per core the other jobs leave idle, ``round(cpus - load_others)``, at least 1 and at most
    ``max_threads``.  A thread that has to share its core waits at every parallel region's end
    for the slowest one: on 2 cores with another job beside it, 2 threads made the weld step
    1.7-1.9x slower than 1 (issue 16; benchmarks/README.md, "Threads under load").

    cpus : the cores this process may run on;  load_others : runnable jobs other than this run
    (the 1-minute load average less what the run itself adds)."""
    if n < THREADS_FROM or max_threads <= 1:
        return 1
    idle = int(math.floor(cpus - load_others + 0.5))
    return max(1, min(max_threads, idle))


def choose_threads(n: int, own: float = 0.0) -> int:
    """Set the numba threads for ``n`` particles by :func:`thread_count` from this machine's
    cores (``os.sched_getaffinity``) and 1-minute load average, of which ``own`` is this run's
    (0 before it starts: the load then counts only the others); returns the count."""
    import os

    import numba

    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        cpus = os.cpu_count() or 1
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):  # no load average: as if the machine were idle
        load = 0.0
    k = thread_count(n, numba.config.NUMBA_NUM_THREADS, cpus, max(0.0, load - own))
    numba.set_num_threads(k)
    return k


class Run:
    """One run of one scene into one folder (module docstring).

    Parameters
    ----------
    scene : Scene;  out_dir : str or Path — refused if it holds another run (``RunFolder``);
    resume : bool — continue this scene's run in ``out_dir`` (bit for bit);
    force : bool — replace the run ``out_dir`` holds;
    checkpoint_wall_s : float, s — overrides ``output.checkpoint_wall_s``;
    wall0 : float — ``time.perf_counter()`` at which the run's wall time starts.
    """

    def __init__(self, scene, out_dir, resume=False, *, force=False, checkpoint_wall_s=None,
                 wall0=None):
        self.scene = scene
        self.out = Path(out_dir)
        # the folder is checked, and a checkpoint read, before anything in it changes
        self.folder = RunFolder(self.out, scene, resume=resume, force=force)
        resume = self.folder.resume_from is not None
        oc = scene.output
        self.wall_clock = WallClock(oc.checkpoint_wall_s if checkpoint_wall_s is None else checkpoint_wall_s)
        #: exchange windows (laser, phase change or surface tension) or output windows
        self.exchange = coupled_scene(scene)
        self.laser = scene.sections.get("laser")
        dom = scene.sections.get("domain")
        self.planes = tuple(dom.symmetry) if dom is not None else ()
        self.sym_axes = plane_axes(self.planes)
        #: copies of the simulated part in the full body (1 without symmetry planes)
        self.full_factor = multiplicity(self.planes)
        self.cfg = scene.sections.get("coupling")
        if self.cfg is None:
            from sph_server.base.scene_sections import CouplingConfig

            self.cfg = CouplingConfig()
        self.wall0 = time.perf_counter() if wall0 is None else wall0
        self.wall_before = 0.0
        self.book = EnergyBook()
        self.keyhole: list[dict] = []
        self.exchanges: list[dict] = []
        self.pvd: list = []
        self.frame_index = 0
        self.checkpoint_index = 1  # output windows: the next scheduled checkpoint
        self.k = 0
        r = None
        if resume:
            self.sim, r = resume_state(self.folder.resume_from, scene, self._restore,
                                       self.folder.accepted_identity)
            if self.folder.added_keys:
                print(f"keyhole: resuming a run written before these settings existed: "
                      f"{', '.join(self.folder.added_keys)} (recorded in run.json)",
                      file=sys.stderr, flush=True)
        else:
            self.sim = Simulation.from_scene(scene)
            self.n_initial = self.sim.particles.n
            self.book.enthalpy_initial_J = total_enthalpy(self.sim)
        self.folder.begin()
        (self.out / "frames").mkdir(parents=True, exist_ok=True)
        if self.exchange:
            (self.out / "surfaces").mkdir(exist_ok=True)
        write_resolved_scene(self.out, scene)
        try:
            self._setup(r)
        except BaseException as exc:
            self.folder.finish("failed", f"{type(exc).__name__}: {exc}")
            raise

    def _restore(self, state, meta):
        """Rebuild the simulation and the run's counters from a checkpoint."""
        sim = Simulation.from_state(self.scene, state, meta["stats"])
        if "runner" not in meta:  # written by output windows
            self.frame_index, self.checkpoint_index = meta["frame_index"], meta["checkpoint_index"]
            self.pvd = [tuple(e) for e in meta["pvd"]]
            self.n_initial = meta["particles_initial"]
            self.book.enthalpy_initial_J = meta["enthalpy_initial_J"]
            return sim, None
        r = meta["runner"]
        self.k, self.frame_index = r["k"], r["frame_index"]
        self.book = EnergyBook(**r["book"])
        self.keyhole, self.exchanges = r["keyhole"], r["exchanges"]
        self.pvd = [tuple(e) for e in r["pvd"]]
        self.n_initial = r["particles_initial"]
        self.wall_before = r["wall_s"]
        return sim, r

    def _setup(self, r):
        """The run's view of the scene's terms and the beam (after the folder is claimed)."""
        sim = self.sim
        if self.exchange:
            choose_threads(sim.particles.n)
        self.phase = sim.term("phase_change")
        self.recoil = sim.term("recoil")
        self.ejection = sim.term("ejection")
        self.heating = sim.term("laser_heating")
        if self.heating is not None:
            self.heating.book = self.book  # the laser heating books into the run's book
        if r is not None:
            evap = r["evaporated"]
            if self.phase is not None:
                self.phase.restore(evap[:3])
            if self.ejection is not None and len(evap) > 3:
                self.ejection.restore(evap[3:])
            if self.recoil is not None:
                self.recoil.unconverged = int(r.get("recoil_unconverged", 0))
        self.path = BeamPath(self.scene, sim, self.cfg, r["z0"] if r is not None else None)
        self.z0 = self.path.z0
        self.beam_surface = BeamSurface(sim, self.path, self.cfg, self.heating) if self.laser else None
        sim.add_permute_listener(self._on_permute)

    # ------------------------------------------------------------------ the beam's view
    def beam_at(self, t) -> dict:
        return self.path.at(t)

    @property
    def beam_pos0(self):
        return self.path.beam_pos0

    def welcome(self) -> dict:
        """The session settings sent to every client (optics table or constant)."""
        return welcome(self.scene, self.sim.materials)

    def surface(self, t):
        """Triangles (m, 3, 3) m, their temperatures (m,) K and the surface particle count
        of the surface near the beam at time t (``sph_server.run.surface``)."""
        return self.beam_surface.surface(t)

    def _attached(self):
        return self.beam_surface.attached()

    def _measure(self, tri, beam, t) -> dict:
        return self.beam_surface.measure(tri, beam, t)

    def _on_permute(self, order):
        if self.beam_surface is not None:
            self.beam_surface.on_permute(order)

    def wall_s(self) -> float:
        return self.wall_before + time.perf_counter() - self.wall0

    # ------------------------------------------------------------------ the loop
    def run(self, server=None, on_progress=None) -> dict:
        """Every window to the end time; ``run.json`` says ``done`` or ``failed``.
        ``server`` answers the surfaces (``sph_server.run.coupling.ExchangeServer``; None
        without a laser)."""
        try:
            summary = self._run(server, on_progress)
        except BaseException as exc:
            self.folder.finish("failed", f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__)
            raise
        self.folder.finish("done")
        return summary

    def _run(self, server, on_progress) -> dict:
        sim = self.sim
        if self.frame_index == 0:
            self._frame()
        if self.keyhole and self.keyhole[-1].get("final") and self._more():
            self.keyhole.pop()  # a resumed run goes on past its old end: that surface is re-measured
        while self._more():
            t_k, t_next = self._window()
            rec = self._begin_window(server, t_k)
            if self.exchange:  # the load changes over a long run: threads again each window
                choose_threads(sim.particles.n, own=1.0)
            steps0 = sim.stats.steps
            self._advance(t_next, stop=self._stop())
            self._end_window(rec, t_k, t_next, steps0, on_progress)
        return self._finish()

    def _more(self) -> bool:
        sim, end = self.sim, self.scene.end_time
        if not self.exchange:
            return sim.t < end - 1e-12 * end
        if self.cfg.exchange_trigger_dx is None:  # fixed intervals: the exchange count
            return self.k < max(1, int(math.ceil(end / self.cfg.exchange_interval_s - 1e-9)))
        return sim.t < end * (1.0 - 1e-12)  # a moving-surface trigger: the time left

    def _frame_time(self, k):
        oc = self.scene.output
        return k * oc.interval if oc.interval > 0 else (0.0 if k == 0 else self.scene.end_time)

    def _checkpoint_time(self, k):
        oc = self.scene.output
        return k * oc.checkpoint_interval if oc.checkpoint_interval > 0 else self.scene.end_time

    def _window(self):
        """(start, end) of the next window, s."""
        sim, end = self.sim, self.scene.end_time
        if not self.exchange:  # to the next frame or checkpoint
            return sim.t, min(self._frame_time(self.frame_index),
                              self._checkpoint_time(self.checkpoint_index), end)
        interval = self.cfg.exchange_interval_s
        if self.cfg.exchange_trigger_dx is None:
            return self.k * interval, min((self.k + 1) * interval, end)
        # exchanges at the surface's pace, exchange_interval_s apart at most
        return sim.t, min(sim.t + interval, end)

    def _begin_window(self, server, t_k):
        """Trace the surface and deposit the tracer's answer (laser); returns the window's
        exchange record (None for an output window)."""
        if not self.exchange:
            return None
        from protocol.stl import encode_stl

        sim, k = self.sim, self.k
        rec = {"step": k, "t": t_k}
        if self.laser is None:
            sim.set_heat_source(np.zeros(sim.particles.n))
            return rec
        tri, tri_T, n_surf = self.surface(t_k)
        stl = encode_stl(tri)
        (self.out / "surfaces" / f"surface_{k:04d}.stl").write_bytes(stl)
        beam = self.beam_at(t_k)
        res = server.exchange(k, t_k, stl, np.maximum(tri_T, 0.0), beam)
        cent, areas = triangle_centroids_areas(tri)
        dep = self.heating.deposit_sources(sim, cent, areas, res.intensity.astype(np.float64),
                                           vertices=self.beam_surface.vertices)
        self.keyhole.append(self._measure(tri, beam, t_k))
        rec.update({"triangles": int(len(tri)), "surface_particles": n_surf,
                    "incident_W": res.incident_W, "absorbed_W": res.absorbed_W,
                    "deposited_W": dep.deposited_W, "followed_W": dep.followed_W,
                    "trace_s": res.trace_s,
                    "exchange_wait_s": res.wait_s})
        self._result = res
        return rec

    def _stop(self):
        """The window's early end: the surface under the beam moved enough, or None."""
        trigger = self.cfg.exchange_trigger_dx
        if not self.exchange or trigger is None or self.laser is None:
            return None
        return self.beam_surface.motion_stop(trigger * self.sim.dx)

    def _advance(self, t_next, stop=None):
        """Physics steps to t_next (or until ``stop()`` says the surface has moved enough);
        an output window takes its wall-clock checkpoints between them."""
        sim = self.sim
        if self.heating is not None and self.laser is not None:
            self.heating.start_window(sim)
        while sim.t < t_next:
            sim.advance(t_limit=t_next)
            if stop is not None and stop():
                break
            if not self.exchange and self.wall_clock.due() and sim.t < t_next:
                self._checkpoint()  # the schedule stays as it is, so a resume steps the same
        if self.beam_surface is not None:
            self.beam_surface.motion_listener = None

    def _end_window(self, rec, t_k, t_next, steps0, on_progress):
        sim, oc, end = self.sim, self.scene.output, self.scene.end_time
        if not self.exchange:
            eps = 1e-12 * end
            if sim.t >= self._frame_time(self.frame_index) - eps or sim.t >= end - eps:
                self._frame()
            if sim.t >= self._checkpoint_time(self.checkpoint_index) - eps or sim.t >= end - eps:
                self._checkpoint(self.checkpoint_index + 1)
            return
        rec["sph_steps"] = sim.stats.steps - steps0
        if self.laser is not None:
            res = self._result
            dt_ex = sim.t - t_k  # = t_next - t_k unless the surface's motion ended it early
            b = self.book
            b.laser_J += self.laser.power_W * dt_ex
            b.absorbed_J += res.absorbed_W * dt_ex
            b.escaped_J += res.escaped_W * dt_ex
            b.lost_J += res.lost_W * dt_ex
            if self.cfg.exchange_trigger_dx is not None:
                rec["triggered_by"] = "interval" if sim.t >= t_next else "surface"
        self.exchanges.append(rec)
        self.k += 1
        if oc.interval > 0 and sim.t >= self.frame_index * oc.interval - 1e-12 * end:
            self._frame()
        every = max(1, round(oc.checkpoint_interval / self.cfg.exchange_interval_s))
        if ((oc.checkpoint_interval > 0 and self.k % every == 0)
                or (self.wall_clock.due() and self._more())):
            self._checkpoint()
        if on_progress is not None:
            on_progress(t=sim.t, t_end=end, steps=sim.stats.steps, exchange=self.k,
                        wall_s=self.wall_s(), particles=sim.particles.n)

    def _finish(self) -> dict:
        """The last surface, frame and checkpoint; ``summary.json`` (and, after exchange
        windows, the final particles and the plots)."""
        sim, oc, end = self.sim, self.scene.output, self.scene.end_time
        if not self.exchange:
            summary = output_summary(self)
            _atomic_write_text(self.out / "summary.json", json.dumps(summary, indent=2))
            return summary
        if self.laser is not None and (not self.keyhole or self.keyhole[-1]["t"] < sim.t - 1e-12 * end):
            self._measure_final()
        if oc.interval <= 0 or not self.pvd or self.pvd[-1][0] < sim.t:
            self._frame()
        self._checkpoint()
        summary = exchange_summary(self)
        _atomic_write_text(self.out / "summary.json", json.dumps(summary, indent=2))
        self._final_particles()
        try:
            from sph_server.run.plots import plot_run

            plot_run(self.out)
        except Exception as exc:  # a plot must never lose a finished run
            summary["stability"]["warnings"].append(f"plotting failed: {exc}")
            _atomic_write_text(self.out / "summary.json", json.dumps(summary, indent=2))
        return summary

    def _measure_final(self):
        """The surface at the end time (no exchange follows it): measured and written."""
        from protocol.stl import encode_stl

        t = self.sim.t
        tri, _, _ = self.surface(t)
        (self.out / "surfaces" / f"surface_{self.k:04d}_final.stl").write_bytes(encode_stl(tri))
        self.keyhole.append({**self._measure(tri, self.beam_at(t), t), "final": True})

    # ------------------------------------------------------------------ output
    def _extra_fields(self):
        """Per-particle fields of a frame beyond the particles' own, one row per particle.

        The recoil term's arrays also hold the rows of the symmetry ghosts of its last
        evaluation (``n_real`` real rows first, the ghosts after them): a frame takes the
        real rows.
        """
        extra = frame_fields(self.sim)
        if self.recoil is not None:
            n = self.sim.particles.n
            for name in ("p_recoil", "p_evap", "T_surface"):
                arr = getattr(self.recoil, name)
                extra[name] = arr[:n] if arr.shape[0] >= n else np.zeros(n)
        return extra or None

    def _frame(self):
        if not self.scene.output.vtk:
            self.frame_index += 1
            return
        name = f"particles_{self.frame_index:06d}.vtu"
        extra = self._extra_fields() if self.exchange else frame_fields(self.sim)
        write_vtu(self.out / "frames" / name, self.sim.particles, extra)
        self.pvd.append((self.sim.t, f"frames/{name}"))
        write_pvd(self.out / "particles.pvd", self.pvd)
        self.frame_index += 1

    def _checkpoint(self, next_index=None):
        """Write the state.  Output windows: ``next_index`` is the next scheduled
        checkpoint's index (a wall-clock checkpoint leaves the schedule as it is)."""
        meta = {"scene_name": self.scene.name, "scene_sha256": scene_identity(self.scene)}
        if not self.exchange:
            if next_index is not None:
                self.checkpoint_index = next_index
            meta.update({"frame_index": self.frame_index, "checkpoint_index": self.checkpoint_index,
                         "pvd": self.pvd, "particles_initial": self.n_initial,
                         "enthalpy_initial_J": self.book.enthalpy_initial_J})
        else:
            ph = self.phase
            meta["runner"] = {
                "k": self.k, "frame_index": self.frame_index, "book": self.book.as_dict(),
                "keyhole": self.keyhole, "exchanges": self.exchanges, "pvd": self.pvd,
                "particles_initial": self.n_initial, "wall_s": self.wall_s(), "z0": self.z0,
                "recoil_unconverged": self.recoil.unconverged if self.recoil else 0,
                "evaporated": (ph.totals() if ph else [0.0, 0.0, 0])
                + (self.ejection.totals() if self.ejection else [0.0, 0.0, 0])}
        write_checkpoint(self.out / CHECKPOINT_NAME, self.sim, meta)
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
        return exchange_summary(self) if self.exchange else output_summary(self)


def run_scene(scene_path, out_dir, resume: bool = False, *, force: bool = False,
              checkpoint_wall_s: float | None = None) -> dict:
    """Run a scene without laser to its end time, writing frames and checkpoints.

    Parameters
    ----------
    scene_path : str or Path — scene TOML.
    out_dir : str or Path — created if needed; everything is written inside it. A folder
        that holds another run is refused (:class:`~sph_server.run.output.RunFolder`).
    resume : bool — continue the run of this scene in ``out_dir`` (bit for bit).
    force : bool — replace the run ``out_dir`` holds.
    checkpoint_wall_s : float, s — overrides ``output.checkpoint_wall_s``.

    Returns
    -------
    dict — the run summary (also written as ``out_dir/summary.json``,
    ``sph_server.run.summary``).
    """
    from sph_server.base.scene import load_scene

    wall0 = time.perf_counter()
    scene = load_scene(scene_path)
    if scene.sections.get("laser") is not None:
        raise ValueError(f"{scene_path}: run_scene runs scenes without [laser]; use the "
                         "coupled server for this one")
    return Run(scene, out_dir, resume=resume, force=force, checkpoint_wall_s=checkpoint_wall_s,
               wall0=wall0).run()
