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


def test_thread_policy_takes_only_idle_cores():
    """The runner's thread count (sph_server.run.loop.thread_count): one thread for small
    runs; above THREADS_FROM one per core the other jobs leave idle, never fewer than 1 nor
    more than allowed."""
    from sph_server.run.loop import THREADS_FROM, thread_count

    big = 2 * THREADS_FROM
    assert thread_count(THREADS_FROM - 1, 2, 2, 0.0) == 1      # small: one thread
    assert thread_count(big, 2, 2, 0.0) == 2                   # idle 2-core machine
    assert thread_count(big, 2, 2, 0.4) == 2                   # background noise
    assert thread_count(big, 2, 2, 0.6) == 1                   # a job beside it: its core is taken
    assert thread_count(big, 2, 2, 1.0) == 1
    assert thread_count(big, 2, 2, 7.0) == 1                   # overloaded: still one
    assert thread_count(big, 1, 16, 0.0) == 1                  # NUMBA_NUM_THREADS = 1
    assert thread_count(big, 8, 16, 10.2) == 6                 # 6 cores idle of 16
    assert thread_count(big, 4, 16, 0.0) == 4                  # at most max_threads


def test_choose_threads_reads_the_load(monkeypatch):
    """choose_threads takes the load less the run's own share from os.getloadavg and the
    cores from os.sched_getaffinity, and sets numba's thread count to the policy's."""
    import os

    from sph_server.run import loop

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    monkeypatch.setattr(os, "getloadavg", lambda: (1.9, 0.0, 0.0))
    monkeypatch.setattr(numba.config, "NUMBA_NUM_THREADS", 2)
    set_to = []
    monkeypatch.setattr(numba, "set_num_threads", set_to.append)
    assert loop.choose_threads(10 * loop.THREADS_FROM, own=1.0) == 1   # 0.9 others: 1 idle core
    assert loop.choose_threads(10 * loop.THREADS_FROM, own=0.0) == 1
    monkeypatch.setattr(os, "getloadavg", lambda: (1.2, 0.0, 0.0))
    assert loop.choose_threads(10 * loop.THREADS_FROM, own=1.0) == 2   # 0.2 others
    assert loop.choose_threads(100, own=1.0) == 1
    assert set_to == [1, 1, 2, 1]
