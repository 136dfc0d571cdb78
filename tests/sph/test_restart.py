"""Restart: run, checkpoint, resume == the uninterrupted run, bit for bit."""

from pathlib import Path

import numpy as np
import pytest

from sph_server.run.output import CheckpointError, read_checkpoint, write_checkpoint
from sph_server.run import run_scene
from sph_server.base.scene import load_scene
from sph_server.solver.simulation import Simulation

ROOT = Path(__file__).resolve().parents[2]


def _scene_text(end_time):
    src = (ROOT / "scenes" / "dam_break_2d.toml").read_text()
    return (src.replace("end_time = 0.3 ", f"end_time = {end_time} ")
               .replace("interval = 0.05 ", "interval = 0.01 ")
               .replace("checkpoint_interval = 0.1", "checkpoint_interval = 0.02"))


def test_run_scene_resume_is_bit_for_bit(tmp_path):
    full, part = tmp_path / "full.toml", tmp_path / "part.toml"
    full.write_text(_scene_text(0.04))
    part.write_text(_scene_text(0.02))
    a = run_scene(full, tmp_path / "a")
    run_scene(part, tmp_path / "b")          # stops at the checkpoint time...
    b = run_scene(full, tmp_path / "b", resume=True)  # ...and goes on with the full scene
    sa, _ = read_checkpoint(tmp_path / "a" / "checkpoint.npz")
    sb, _ = read_checkpoint(tmp_path / "b" / "checkpoint.npz")
    assert sa.keys() == sb.keys()
    for key in sa:
        assert np.array_equal(sa[key], sb[key]), key
    assert a["steps"] == b["steps"] and a["frames"] == b["frames"] == 5
    assert (tmp_path / "b" / "scene_resolved.json").exists()
    vtu_a = sorted((tmp_path / "a" / "frames").glob("*.vtu"))
    vtu_b = sorted((tmp_path / "b" / "frames").glob("*.vtu"))
    assert [p.read_bytes() for p in vtu_a] == [p.read_bytes() for p in vtu_b]


def test_simulation_state_roundtrip_with_heat(tmp_path):
    scene = load_scene(ROOT / "scenes" / "heat_conduction_slab.toml")
    sim = Simulation.from_scene(scene)
    sim.advance_to(0.003)
    write_checkpoint(tmp_path / "c.npz", sim, {"k": 1})
    sim.advance_to(0.006)
    state, meta = read_checkpoint(tmp_path / "c.npz")
    assert meta["k"] == 1
    resumed = Simulation.from_state(scene, state, meta["stats"])
    resumed.advance_to(0.006)
    assert np.array_equal(resumed.particles.h, sim.particles.h)
    assert np.array_equal(resumed.particles.T, sim.particles.T)
    assert resumed.stats.steps == sim.stats.steps and resumed.t == sim.t


def test_corrupt_checkpoint_is_refused(tmp_path):
    scene = load_scene(ROOT / "scenes" / "heat_conduction_slab.toml")
    sim = Simulation.from_scene(scene)
    path = tmp_path / "c.npz"
    write_checkpoint(path, sim, {})
    state, meta = read_checkpoint(path)
    state["particle_h"][0] += 1.0  # tamper and re-save without a new checksum
    with np.load(path) as z:
        checksum = z["checksum"]
    np.savez(path, checksum=checksum, meta_json=np.frombuffer(
        __import__("json").dumps(meta).encode(), dtype=np.uint8), **state)
    try:
        read_checkpoint(path)
    except CheckpointError as exc:
        assert "checksum" in str(exc)
    else:
        raise AssertionError("a tampered checkpoint was accepted")


# ----------------------------------------------------------------------------- issue 12 item 7
def _good_checkpoint(path):
    scene = load_scene(ROOT / "scenes" / "heat_conduction_slab.toml")
    write_checkpoint(path, Simulation.from_scene(scene), {"k": 1})
    return path


def _truncated(p):
    data = _good_checkpoint(p).read_bytes()
    p.write_bytes(data[: len(data) // 2])


def _empty(p):
    p.write_bytes(b"")


def _garbage(p):
    p.write_bytes(bytes(range(256)) * 40)


def _pickle_file(p):
    import pickle

    p.write_bytes(pickle.dumps({"x": 1}))


def _object_array(p):
    np.savez(p, checksum=np.zeros(4, np.uint8), meta_json=np.array([{"a": 1}], dtype=object))


def _single_npy(p):
    with open(p, "wb") as fh:
        np.save(fh, np.arange(3.0))


def _no_checksum(p):
    np.savez(p, particle_x=np.zeros((2, 2)))


def _bad_meta(p):
    from sph_server.run.output import _checksum

    arrays = {"meta_json": np.frombuffer(b"\xff{not json", dtype=np.uint8)}
    np.savez(p, checksum=np.frombuffer(_checksum(arrays).encode(), np.uint8), **arrays)


@pytest.mark.parametrize("damage, what", [
    (_truncated, "corrupt or truncated"), (_empty, "corrupt or truncated"),
    (_garbage, "corrupt or truncated"), (_pickle_file, "corrupt or truncated"),
    (_object_array, "corrupt or truncated"), (_single_npy, "not a checkpoint"),
    (_no_checksum, "not a keyhole checkpoint"), (_bad_meta, "metadata is not JSON"),
])
def test_a_damaged_checkpoint_is_refused_naming_the_file(tmp_path, damage, what):
    """Issue 12 item 7: BadZipFile, EOFError and pickle messages without the file's name.
    Every damage is one CheckpointError naming the file and what is wrong; nothing is ever
    unpickled."""
    path = tmp_path / "checkpoint.npz"
    damage(path)
    with pytest.raises(CheckpointError) as exc:
        read_checkpoint(path)
    assert str(path) in str(exc.value) and what in str(exc.value), str(exc.value)
