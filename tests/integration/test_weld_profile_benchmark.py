"""benchmarks/weld_profile.py resumes a run folder of the tiny weld and reports consistent numbers."""

import json
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_weld_profile_benchmark_on_the_tiny_weld(tmp_path):
    sys.path.insert(0, str(ROOT))
    from benchmarks import weld_profile
    from benchmarks.bitwise import _scene_copy
    from sph_server.base.scene import load_scene
    from tests.direct_exchange import run_direct

    scene = _scene_copy("tests/data/tiny_spot_weld.toml@1e-4", tmp_path)
    run_direct(load_scene(scene), tmp_path / "run")  # ends with a checkpoint at 0.1 ms
    before = sorted(p.name for p in (tmp_path / "run").iterdir())
    out = tmp_path / "profile.json"
    assert weld_profile.main(["--resume", str(tmp_path / "run"), "--scene",
                              "tests/data/tiny_spot_weld.toml", "--end", "1.3e-4",
                              "--warm", "1e-5", "--bare-steps", "3", "--profile",
                              "--json", str(out), "--work", str(tmp_path)]) == 0
    r = json.loads(out.read_text())
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == before  # a copy was run
    assert r["t_start_s"] == pytest.approx(1e-4) and r["t_end_s"] == pytest.approx(1.3e-4)
    assert r["steps"] > 0 and r["exchanges"] >= 1
    # every step evaluates the rates once at the predicted state; builds add to that
    assert r["evaluations"] >= r["steps"]
    parts = r["parts_wall_cpu_calls"]
    # the parts and the rest add up to the loop (the rest may be slightly negative: timers)
    assert sum(v[1] for v in parts.values()) == pytest.approx(r["loop_cpu_s"], rel=1e-6)
    assert parts["SPH steps (_advance)"][1] > 0.5 * r["loop_cpu_s"]
    prof = r["profile_cpu_s"]
    assert prof["step (all)"][1] == r["steps"] and prof["evaluate (all terms)"][1] == r["evaluations"]
    assert prof["neighbour build (_rebuild_neighbours)"][1] == r["builds"]
    for key in ("bare", "bare_nobuild"):
        assert r[key]["cpu_us_per_particle_step"] > 0
    assert r["bare_nobuild"]["builds"] == 0
    shutil.rmtree(tmp_path / "run")
