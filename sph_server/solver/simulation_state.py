"""A Simulation's state for checkpoints: what ``checkpoint.npz`` holds, and the way back.

``simulation_state(sim)`` is every array and scalar a resume needs (particles, symmetry
ghosts, rates, neighbour list, time, the elastic solid's stress and stress-free state, the
solid's substep rates, the conduction's lagged configuration); ``restore_simulation(Simulation,
scene, state, stats)`` rebuilds a simulation that continues bit for bit.
"""

from __future__ import annotations

import numpy as np

from sph_server.base import particles as P
from sph_server.base.scene_particles import scene_materials
from sph_server.solver.step_stats import SimulationStats


def simulation_state(sim) -> dict:
    """Everything needed to resume ``sim`` (a Simulation, its rows with ghosts) bit for bit."""
    st = {f"particle_{k}": v for k, v in sim._real.state().items()}
    if sim.ghosts is not None:
        st.update(sim.ghosts.state())
    st.update({
        "rate_a": sim.a.copy(), "rate_drho": sim.drho.copy(), "rate_dh": sim.dh.copy(),
        "nbr_start": sim.nbr_start.copy(), "nbr_idx": sim.nbr_idx.copy(),
        "scalars": np.array([sim.t, sim.dt, sim._disp_bound]),
        "heat_source_on": np.array(sim.heat_source_on),
    })
    if sim.neighbour_check == "pairs" and sim._x_ref is not None:
        # the build's positions, for the same builds after a resume (only with "pairs": a
        # "fastest" checkpoint keeps its format)
        st.update({"nbr_x_ref": sim._x_ref.copy(), "nbr_ref_far": sim._ref_far.copy(),
                   "nbr_ref_offset": np.array(sim._ref_offset),
                   "source_follow": np.array([sim._follow_bound, sim._follow_ticks])})
    if sim.elastic:
        st.update({"solid_S": sim.S.copy(), "rate_dS": sim.dS.copy(),
                   "solid_rho_free": sim.rho_free.copy(),
                   "solid_T_free": sim.T_free.copy()})
        if np.any(sim.w_ref != sim.w_dp):
            # only once a particle froze closer than dx (activate_reference_spacing): a
            # checkpoint without it has every row at W(dx), and keeps its earlier format
            st["solid_w_ref"] = sim.w_ref.copy()
    if sim.tl and sim.tl_ref is not None:
        # the total-Lagrangian reference: its positions and densities, F there and now
        st.update({"tl_x": sim.tl_ref["x"].copy(), "tl_rho": sim.tl_ref["rho"].copy(),
                   "tl_F_prev": sim.F_prev.copy(), "tl_F": sim.F_cur.copy()})
    if sim.multirate:
        st.update({"rate_a_solid": sim.a_fast.copy(),
                   "rate_drho_solid": sim.drho_fast.copy()})
    cond = sim.term("conduction")
    if cond is not None and cond.lag and cond.x_geo is not None:
        # the lagged configuration of the conduction (solver.solid_conduction_tolerance)
        st.update({"conduction_x_lagged": cond.x_geo.copy(),
                   "conduction_rho_lagged": cond.rho_geo.copy()})
    return st


def restore_simulation(cls, scene, state: dict, stats: dict | None = None):
    """Rebuild a ``cls`` (Simulation) from :func:`simulation_state` (same scene physics)."""
    materials, params_table = scene_materials(scene)
    pstate = {k[len("particle_"):]: v for k, v in state.items() if k.startswith("particle_")}
    dim = pstate["x"].shape[1]
    if dim != scene.dim:
        raise ValueError(f"checkpoint has dim {dim}, scene has dim {scene.dim}")
    particles = P.Particles.from_state(dim, pstate)
    sim = cls(scene, particles, materials, params_table)
    if sim.ghosts is not None:
        if "ghost_src" not in state:
            raise ValueError("checkpoint has no symmetry ghosts: it was written without "
                             "domain.symmetry, the scene asks for it")
        sim.ghosts.restore(particles, state)
        sim.particles = sim.ghosts.view(particles)
    sim._allocate()
    if sim.elastic:
        if "solid_S" not in state:
            raise ValueError("checkpoint has no solid stress: it was written with "
                             "physics.solid = 'rigid', the scene asks for 'elastic'")
        sim.S[:] = state["solid_S"]
        sim.dS[:] = state["rate_dS"]
        sim.rho_free[:] = state["solid_rho_free"]
        sim.T_free[:] = state["solid_T_free"]
        # without the key every row is at the lattice's W(dx) (simulation_state)
        sim.w_ref[:] = state["solid_w_ref"] if "solid_w_ref" in state else sim.w_dp
    sim._update_masks()
    sim.a[:] = state["rate_a"]
    sim.drho[:] = state["rate_drho"]
    if sim.has_thermal:
        sim.dh[:] = state["rate_dh"]
        sim._thermal(sim.particles.h)
    sim.nbr_start = np.array(state["nbr_start"], dtype=np.int64)
    sim._nbr_buffer = np.empty(int(state["nbr_idx"].shape[0] * 1.2) + 16, dtype=np.int32)
    sim.nbr_idx = sim._nbr_buffer[: state["nbr_idx"].shape[0]]
    sim.nbr_idx[:] = state["nbr_idx"]
    sim._wall_rows = None
    sim.t, sim.dt, sim._disp_bound = (float(v) for v in state["scalars"])
    sim.heat_source_on = bool(state["heat_source_on"])
    if "nbr_x_ref" in state and state["nbr_x_ref"].shape[0] == particles.n:
        sim._x_ref = np.array(state["nbr_x_ref"], dtype=np.float64)
        sim._ref_far = np.array(state["nbr_ref_far"], dtype=np.float64)
        sim._ref_offset = float(state["nbr_ref_offset"])
    if "source_follow" in state:
        sim._follow_bound = float(state["source_follow"][0])
        sim._follow_ticks = int(state["source_follow"][1])
    sim._rates_valid = True
    if sim.multirate and "rate_a_solid" in state:
        sim.a_fast[:] = state["rate_a_solid"]
        sim.drho_fast[:] = state["rate_drho_solid"]
    elif sim.elastic and sim.multirate != ("rate_a_solid" in state):
        # written with another solver.solid_substeps: its rates split the solid's force
        # otherwise; evaluate them afresh (the resume is then not bit for bit)
        sim._rates_valid = False
    cond = sim.term("conduction")
    if (cond is not None and cond.lag and "conduction_x_lagged" in state
            and state["conduction_x_lagged"].shape[0] == particles.n):
        cond.x_geo = np.array(state["conduction_x_lagged"], dtype=np.float64)
        cond.rho_geo = np.array(state["conduction_rho_lagged"], dtype=np.float64)
    if stats is not None:
        sim.stats = SimulationStats.from_dict(stats)
    if sim.tl and "tl_x" in state:
        sim._tl_update_reference((state["tl_x"], state["tl_rho"], state["tl_F_prev"],
                                  state["tl_F"]))
    if sim.tl:
        sim._tl_builds = sim.stats.neighbour_builds
    sim.particles = particles
    return sim
