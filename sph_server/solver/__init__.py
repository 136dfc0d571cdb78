"""The time integration: :class:`~sph_server.solver.simulation.Simulation` (state, rates from the
terms, dt, retries, checkpoints), the integrator, the checkpoint state and step statistics."""
