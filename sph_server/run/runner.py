"""Run a scene: SPH alone, or co-simulated with the ray tracer (paper §4, Fig. 2).

Every scene runs through the one loop of ``sph_server.run.loop.Run``; a scene without
``[laser]`` needs no client. A scene with ``[laser]`` exchanges with the ray tracer every
``coupling.exchange_interval_s`` of simulated time (default 0.1 ms as in the paper):

1. surface detection near the beam (cover vector + scan cone, eqs. 11–12);
2. surface reconstruction (the paper's 2D Delaunay lifted in z, or marching cubes of the
   colour function, which keeps undercuts); per-triangle temperature;
3. the surface (binary STL + temperatures + beam state) goes to the client, the absorbed
   intensity per triangle comes back (``sph_server.run.coupling.ExchangeServer``);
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
(``sph_server.base.symmetry``). The ray tracer still sees the whole body: the surface particles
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

from sph_server.run.loop import Run, choose_threads as _choose_threads  # noqa: F401
from sph_server.run.optics_table import read_optics_csv  # noqa: F401  (re-exported)
from sph_server.run.surface import visible_from_above as _visible_from_above  # noqa: F401
from sph_server.base.scene import load_scene
from sph_server.terms.laser_heating import EnergyBook  # noqa: F401  (re-exported)

#: the run of one scene (the name under which tests and benchmarks know it)
CoupledRun = Run


def run(scene_path, out_dir, *, endpoint="tcp://127.0.0.1:5555", resume=False, force=False,
        checkpoint_wall_s=None, allow_remote=False, peer_timeout_s=30.0, client_wait_s=600.0,
        surface_timeout_s=300.0, on_listen=None, on_progress=None, tracers=1,
        ray_shares=None) -> dict:
    """Run ``scene_path`` into ``out_dir``; returns the summary (also ``summary.json``).

    ``resume`` continues the run of this scene in ``out_dir``, ``force`` replaces the run it
    holds (``sph_server.run.output.RunFolder``); ``checkpoint_wall_s`` overrides the scene's
    ``output.checkpoint_wall_s``; ``tracers`` and ``ray_shares`` go to the ExchangeServer
    (K clients at once, S shares of each surface's rays). A scene with ``[laser]`` listens on
    ``endpoint`` for the ray tracer (``on_listen(address, True)``); any other runs without one
    (``on_listen(None, False)``)."""
    scene = load_scene(scene_path)
    run_ = Run(scene, out_dir, resume=resume, force=force, checkpoint_wall_s=checkpoint_wall_s)
    server = None
    if run_.laser is not None:
        from sph_server.run.coupling import ExchangeServer

        server = ExchangeServer(run_.welcome(), endpoint, allow_remote=allow_remote,
                                peer_timeout_s=peer_timeout_s, client_wait_s=client_wait_s,
                                surface_timeout_s=surface_timeout_s, tracers=tracers,
                                shares=ray_shares)
        if on_listen is not None:
            on_listen(server.address, True)
    elif on_listen is not None:
        on_listen(None, False)
    try:
        summary = run_.run(server, on_progress if run_.exchange else None)
    finally:
        if server is not None:
            server.close({"steps": run_.sim.stats.steps, "sim_time_s": run_.sim.t})
    return summary
