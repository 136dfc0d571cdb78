"""Exchanges triggered by the surface's motion (issue 11, item 1; ``coupling.exchange_trigger_dx``)."""

import numpy as np
import pytest

from sph_server.base.scene import SceneError, scene_from_dict
from tests.direct_exchange import run_direct
from tests.stiff.test_extreme_cases import plate_doc


def _doc(trigger):
    doc = plate_doc(power=20000.0, spot=1e-4, dx=20e-6, end=3e-6, interval=1e-6, nx=5, nz=3)
    if trigger is not None:
        doc["coupling"]["exchange_trigger_dx"] = trigger
    return doc


def test_a_moving_surface_triggers_exchanges_and_the_book_still_closes(tmp_path):
    fixed, _, _ = run_direct(scene_from_dict(_doc(None), str(tmp_path / "a.toml")), tmp_path / "a")
    s, run, _ = run_direct(scene_from_dict(_doc(0.05), str(tmp_path / "b.toml")), tmp_path / "b")
    log = s["exchange_log"]
    t = np.array([e["t"] for e in log])
    assert fixed["exchanges"] == 3
    # more exchanges than the fixed intervals, never further apart than the interval
    assert s["exchanges"] > fixed["exchanges"]
    assert np.all(np.diff(np.append(t, s["sim_time_s"])) <= 1e-6 * (1 + 1e-9))
    assert any(e["triggered_by"] == "surface" for e in log)
    assert s["sim_time_s"] == pytest.approx(3e-6, rel=1e-12)
    e = s["energy"]
    assert e["laser_J"] == pytest.approx(20000.0 * 3e-6, rel=1e-12)
    assert e["absorbed_J"] + e["escaped_J"] + e["lost_J"] == pytest.approx(e["laser_J"], rel=1e-9)
    assert abs(e["residual_rel"]) < 1e-9


def test_trigger_must_be_positive():
    doc = _doc(0.0)
    with pytest.raises(SceneError, match="exchange_trigger_dx"):
        scene_from_dict(doc, "x.toml")
