"""Particle storage: add within capacity, delete with order kept, permutation returned."""

import numpy as np
import pytest

from sph_server.base.particles import FIELDS, Particles


def test_add_delete_keeps_order_and_capacity():
    p = Particles(3, 10)
    p.add(np.arange(18.0).reshape(6, 3), m=np.arange(6.0), rho=1000.0)
    assert p.n == 6 and p.capacity == 10
    store_x = p._store["x"]
    keep = p.delete(np.array([False, True, False, True, False, False]))
    assert keep.tolist() == [0, 2, 4, 5]
    assert p.m.tolist() == [0.0, 2.0, 4.0, 5.0]
    assert p.x.shape == (4, 3) and np.all(p.rho == 1000.0)
    p.add(np.zeros((6, 3)))  # fits the capacity: no reallocation
    assert p._store["x"] is store_x
    p.add(np.zeros((5, 3)))  # does not: grows
    assert p.capacity >= 15 and p.n == 15
    assert p.m[:4].tolist() == [0.0, 2.0, 4.0, 5.0]


def test_every_field_listed_with_unit_and_state_roundtrip():
    p = Particles(2, 0)
    p.add(np.ones((3, 2)), T=300.0, kind=2)
    for name, (_, _, unit, meaning) in FIELDS.items():
        assert unit and meaning
        assert p.field(name).shape[0] == 3
    q = Particles.from_state(2, p.state())
    for name in FIELDS:
        assert np.array_equal(q.field(name), p.field(name))


def test_bad_input_is_named():
    p = Particles(2, 4)
    with pytest.raises(ValueError, match=r"shape \(k, 2\)"):
        p.add(np.zeros((3, 3)))
    with pytest.raises(KeyError, match="temperature"):
        p.add(np.zeros((1, 2)), temperature=3.0)
    with pytest.raises(ValueError, match="dim must be 2 or 3"):
        Particles(1, 4)
