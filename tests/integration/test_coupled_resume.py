"""A coupled run resumed from its checkpoint ends bit for bit where the uninterrupted run ends."""

import tomllib
from pathlib import Path

import numpy as np
import pytest

from sph_server.run.runner import CoupledRun
from sph_server.base.scene import scene_from_dict
from tests.direct_exchange import DirectExchange

SCENE = Path(__file__).resolve().parents[1] / "data" / "e2e_spot_weld.toml"
pytestmark = pytest.mark.timeout(300)


def _scene(end_time):
    doc = tomllib.loads(SCENE.read_text())
    doc["end_time"] = end_time
    doc["output"] = {"interval": 5e-5}
    return scene_from_dict(doc, str(SCENE))


def test_resume_is_bit_for_bit(tmp_path):
    full = CoupledRun(_scene(1.5e-4), tmp_path / "full")
    s_full = full.run(DirectExchange(full))
    part = CoupledRun(_scene(1.0e-4), tmp_path / "part")  # stops after two exchanges
    part.run(DirectExchange(part))
    resumed = CoupledRun(_scene(1.5e-4), tmp_path / "part", resume=True)
    s_res = resumed.run(DirectExchange(resumed))
    a, b = full.sim.particles, resumed.sim.particles
    assert a.n == b.n
    for name in ("x", "v", "rho", "h", "T", "phase", "n_transitions", "q_source"):
        assert np.array_equal(a.field(name), b.field(name)), name
    assert s_full["steps"] == s_res["steps"] and s_full["exchanges"] == s_res["exchanges"] == 3
    for key in ("laser_J", "absorbed_J", "deposited_J", "enthalpy_gain_J", "evaporated_J"):
        assert s_full["energy"][key] == s_res["energy"][key], key
    assert s_full["keyhole"] == s_res["keyhole"]
