"""Issue 6 end to end: sph-server and raytracer-client as two OS processes over loopback on
a quick laser scene — energy book closed, summary.json complete, the keyhole deepening."""

import json
from pathlib import Path

import numpy as np
import pytest

from protocol.stl import read_stl_file

from .helpers import kill_all, start_client, start_server

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

SCENE = Path(__file__).resolve().parents[1] / "data" / "e2e_spot_weld.toml"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("e2e") / "run"
    server = client = None
    try:
        server, address = start_server([str(SCENE), "--out", str(out)])
        client = start_client(address)
        assert server.wait(240) == 0, server.stderr.read()
        assert client.wait(60) == 0, client.stderr.read()
    finally:
        kill_all(server, client)
    return out


def test_summary_is_complete_and_energy_book_closes(run_dir):
    s = json.loads((run_dir / "summary.json").read_text())
    for key in ("scene", "sim_time_s", "wall_time_s", "steps", "exchanges", "particles_initial",
                "particles_evaporated", "keyhole", "energy", "stability"):
        assert key in s, key
    assert s["exchanges"] == 3 and abs(s["sim_time_s"] - 1.5e-4) < 1e-12
    e = s["energy"]
    for key in ("laser_J", "absorbed_J", "enthalpy_gain_J", "evaporated_J", "residual_rel"):
        assert np.isfinite(e[key]), key
    assert abs(e["laser_J"] - 3000.0 * 1.5e-4) < 1e-9
    # the tracer's book: every watt absorbed, escaped or lost
    assert abs(e["absorbed_J"] + e["escaped_J"] + e["lost_J"] - e["laser_J"]) < 1e-9 * e["laser_J"]
    assert 0.2 < e["absorbed_J"] / e["laser_J"] < 0.9
    # the SPH book: enthalpy gain + evaporated + ejected = deposited (issue: below 1 %)
    assert abs(e["residual_rel"]) < 1e-2
    # what the particles got is what the tracer absorbed, less the booked source losses
    assert e["deposited_J"] <= e["absorbed_J"] * (1 + 1e-6)  # intensities travel as float32
    assert e["deposited_J"] > 0.9 * (e["absorbed_J"] - e["source_lost_J"])
    assert s["stability"]["smallest_dt"] > 0


def test_keyhole_deepens(run_dir):
    kh = json.loads((run_dir / "summary.json").read_text())["keyhole"]
    depths = [k["depth_m"] for k in kh]
    assert len(kh) == 4 and abs(kh[-1]["t"] - 1.5e-4) < 1e-12  # 3 exchanges + the end time
    assert depths[0] == 0.0
    assert all(b >= a for a, b in zip(depths, depths[1:])) and depths[-1] > depths[0]
    for k in kh:
        assert abs(k["aspect_ratio"] - k["depth_m"] / 1.5e-4) < 1e-12


def test_outputs_for_paraview_and_plots(run_dir):
    stls = sorted((run_dir / "surfaces").glob("surface_*.stl"))
    assert len(stls) == 4  # one per exchange, and the surface at the end time
    for p in stls:
        tri = read_stl_file(p)
        assert len(tri) > 100 and np.isfinite(tri).all()
    assert (run_dir / "particles.pvd").exists() and len(list((run_dir / "frames").glob("*.vtu"))) >= 2
    assert (run_dir / "checkpoint.npz").exists() and (run_dir / "scene_resolved.json").exists()
    for name in ("keyhole.png", "temperature_section.png", "phase_transitions.png"):
        assert (run_dir / name).stat().st_size > 1000, name
