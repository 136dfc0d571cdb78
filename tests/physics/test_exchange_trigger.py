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


def test_fixed_sources_with_the_trigger_get_a_notice_in_the_summary():
    """``source_follow = "none"`` with the trigger is not shown to converge (docs/results.md,
    "Exchanges at the surface's pace"): ``summary.json`` says so in ``stability.warnings``;
    the default rule, and "none" with fixed intervals (the paper-literal setting), get none."""
    from types import SimpleNamespace

    from sph_server.base.scene_sections import CouplingConfig
    from sph_server.run.summary import coupling_warnings, exchange_summary
    from sph_server.solver.step_stats import SimulationStats
    from sph_server.terms.laser_heating import EnergyBook

    assert coupling_warnings(CouplingConfig()) == []
    assert coupling_warnings(CouplingConfig(exchange_trigger_dx=0.5)) == []
    assert coupling_warnings(CouplingConfig(source_follow="none")) == []
    (note,) = coupling_warnings(CouplingConfig(source_follow="none", exchange_trigger_dx=0.5))
    assert "source_follow = 'none'" in note and "exchange_trigger_dx = 0.5" in note
    assert "\n" not in note

    def summary(cfg):
        particles = SimpleNamespace(m=np.ones(2), h=np.zeros(2), n=2)
        sim = SimpleNamespace(particles=particles, has_thermal=True, stats=SimulationStats(),
                              t=1e-6, dx=5e-5, h=6.5e-5)
        run = SimpleNamespace(sim=sim, book=EnergyBook(deposited_J=1.0), phase=None,
                              ejection=None, full_factor=1, recoil=None,
                              scene=SimpleNamespace(name="fake"), wall_s=lambda: 0.0,
                              exchanges=[], n_initial=2, keyhole=[], planes=(), cfg=cfg)
        return exchange_summary(run)["stability"]["warnings"]

    assert summary(CouplingConfig(source_follow="none", exchange_trigger_dx=0.5)) == [note]
    assert summary(CouplingConfig(source_follow="none")) == []


@pytest.mark.parametrize("path, notes", [
    ("scenes/spot_weld_iron_paper.toml", 0),          # paper-literal: fixed 0.1 ms, no notice
    ("scenes/seam_weld_aluminium_paper.toml", 0),
    ("scenes/spot_weld_iron_quarter.toml", 0),        # the default rule with the trigger
    ("benchmarks/scenes/exchange_trigger/swq_trigger_0.5_follow_none.toml", 1),
])
def test_which_shipped_scenes_get_the_notice(path, notes):
    from pathlib import Path

    from sph_server.base.scene import load_scene
    from sph_server.run.summary import coupling_warnings

    root = Path(__file__).resolve().parents[2]
    scene = load_scene(root / path)
    assert len(coupling_warnings(scene.sections["coupling"])) == notes


def test_no_scene_the_project_ships_for_users_gets_the_notice():
    """The retired rule with the trigger is only in a study scene (benchmarks/scenes)."""
    from pathlib import Path

    from sph_server.base.scene import load_scene
    from sph_server.run.summary import coupling_warnings

    root = Path(__file__).resolve().parents[2]
    paths = sorted(p for p in (root / "scenes").rglob("*.toml")
                   if "sweeps" not in p.parts and "materials" not in p.parts)
    assert len(paths) > 10
    for path in paths:
        cfg = load_scene(path).sections.get("coupling")
        assert cfg is None or coupling_warnings(cfg) == [], path
