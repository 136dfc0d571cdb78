"""Thread use: small kernels run on one thread, and no result depends on the thread count."""

import numba
import numpy as np
import pytest

from sph_server.solver.integrator import serial_below


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
def test_serial_below_sets_one_thread_and_restores():
    numba.set_num_threads(2)
    try:
        with serial_below(10, 100):
            assert numba.get_num_threads() == 1
        assert numba.get_num_threads() == 2
        with serial_below(100, 100):
            assert numba.get_num_threads() == 2
        with pytest.raises(RuntimeError):
            with serial_below(10, 100):
                raise RuntimeError("inside")
        assert numba.get_num_threads() == 2
    finally:
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
def test_dam_break_steps_identical_on_one_and_two_threads():
    """A few steps of the 2D dam break (fluid, walls, every parallel kernel of a step) give the
    same state bit for bit on 1 and on 2 threads."""
    from pathlib import Path

    from sph_server.base.scene import load_scene
    from sph_server.solver.simulation import Simulation

    scene = load_scene(Path(__file__).resolve().parents[2] / "scenes" / "dam_break_2d.toml")
    states = []
    for threads in (1, 2):
        numba.set_num_threads(threads)
        try:
            sim = Simulation.from_scene(scene)
            for _ in range(5):
                sim.step()
            states.append((sim.particles.x.copy(), sim.particles.v.copy(), sim.particles.rho.copy()))
        finally:
            numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    for a, b in zip(*states):
        np.testing.assert_array_equal(a, b)
