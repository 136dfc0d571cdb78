"""Run folders that cannot be mixed (DESIGN.md "Run folders", issue 12 items 2 and 10).

A run folder belongs to one run: ``run.json`` names its scene, start and state; a run refuses
a non-empty folder that is not its own (and changes nothing in it), ``--resume`` continues
only a run of the same scene, ``--force`` replaces the run. Wall-clock checkpoints let a
killed run continue, bit for bit.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sph_server.run.output import CheckpointError, RunFolderError, read_checkpoint
from sph_server.run import run_scene

from .helpers import ENV, kill_all

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

ROOT = Path(__file__).resolve().parents[2]
DAM = (ROOT / "scenes" / "dam_break_2d.toml").read_text()


def _scene(tmp_path, name, *, end_time=0.01, interval=0.0025, c0=20.0, extra="") -> Path:
    """The dam break, short: 0.01 s is ~130 steps of 1418 particles."""
    text = (DAM.replace("end_time = 0.3 ", f"end_time = {end_time} ")
               .replace("interval = 0.05 ", f"interval = {interval} ")
               .replace("checkpoint_interval = 0.1", "checkpoint_interval = 0.0")
               .replace("c0 = 20.0 ", f"c0 = {c0} "))
    path = tmp_path / name
    path.write_text(text + extra)
    return path


def _snapshot(folder: Path) -> dict:
    """Every file under ``folder``: relative path -> (bytes, mtime in ns)."""
    return {str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _cli(*args, timeout_s=240):
    """``keyhole`` as its console script runs it; returns (exit status, stderr)."""
    proc = subprocess.run([sys.executable, "-c", "import sys; from sph_server.cli import keyhole_main; "
                           "sys.exit(keyhole_main())", *args], cwd=ROOT, env=ENV,
                          capture_output=True, text=True, timeout=timeout_s)
    return proc.returncode, proc.stderr


def test_run_json_names_the_scene_its_start_and_state(tmp_path):
    scene = _scene(tmp_path, "a.toml")
    run_scene(scene, tmp_path / "out")
    rec = json.loads((tmp_path / "out" / "run.json").read_text())
    assert rec["state"] == "done" and rec["scene"]["name"] == "dam_break_2d"
    assert rec["scene"]["path"] == str(scene.resolve())
    assert len(rec["scene"]["sha256"]) == 64 and len(rec["scene"]["file_sha256"]) == 64
    assert rec["started"].endswith("Z") and rec["resumed"] == []


def test_keyhole_run_of_another_scene_into_a_run_folder_is_refused_and_changes_nothing(tmp_path):
    """Issue 12 item 2: `keyhole run B --out DIR_of_run_A` overwrote A's files, left A's later
    frames mixed with B's, and exited 0."""
    a = _scene(tmp_path, "a.toml", interval=0.001)           # 11 frames
    b = _scene(tmp_path, "b.toml", interval=0.005, c0=25.0)   # 3 frames, another scene
    out = tmp_path / "out"
    rc, err = _cli("run", str(a), "--out", str(out), "--no-progress")
    assert rc == 0, err
    before = _snapshot(out)
    rc, err = _cli("run", str(b), "--out", str(out), "--no-progress")
    assert rc != 0
    assert "another scene" in err and "--force" in err and "--resume" in err, err
    assert _snapshot(out) == before
    # --force replaces the run: none of A's frames is left beside B's
    rc, err = _cli("run", str(b), "--out", str(out), "--no-progress", "--force")
    assert rc == 0, err
    rec = json.loads((out / "run.json").read_text())
    assert rec["scene"]["path"] == str(b.resolve()) and rec["state"] == "done"
    assert len(list((out / "frames").glob("*.vtu"))) == 3
    assert json.loads((out / "summary.json").read_text())["frames"] == 3


def test_rerunning_a_scene_without_resume_keeps_its_checkpoint(tmp_path):
    """Issue 12 item 2: a rerun without --resume silently replaced an interrupted run's checkpoint."""
    scene = _scene(tmp_path, "a.toml")
    out = tmp_path / "out"
    run_scene(scene, out)
    rec = json.loads((out / "run.json").read_text())
    rec["state"] = "running"  # as a run killed mid-way leaves it
    (out / "run.json").write_text(json.dumps(rec))
    before = _snapshot(out)
    with pytest.raises(RunFolderError) as exc:
        run_scene(scene, out)
    assert "this scene" in str(exc.value) and "--resume" in str(exc.value) and "--force" in str(exc.value)
    assert _snapshot(out) == before


def test_a_refused_resume_changes_nothing_in_the_folder(tmp_path):
    """Issue 12 item 10: a resume refused (checkpoint of another scene) rewrote scene_resolved.json."""
    a, b = _scene(tmp_path, "a.toml"), _scene(tmp_path, "b.toml", c0=25.0)
    out = tmp_path / "out"
    run_scene(a, out)
    before = _snapshot(out)
    time.sleep(0.01)  # a rewrite would show in the mtimes
    with pytest.raises(RunFolderError) as exc:
        run_scene(b, out, resume=True)
    assert "another scene" in str(exc.value) and "Nothing was changed" in str(exc.value)
    assert _snapshot(out) == before


def test_a_resume_with_a_damaged_checkpoint_names_it_and_changes_nothing(tmp_path):
    scene = _scene(tmp_path, "a.toml")
    out = tmp_path / "out"
    run_scene(scene, out)
    ckpt = out / "checkpoint.npz"
    ckpt.write_bytes(ckpt.read_bytes()[:1000])
    before = _snapshot(out)
    with pytest.raises(CheckpointError, match=str(ckpt)):
        run_scene(scene, out, resume=True)
    assert _snapshot(out) == before


def test_resume_continues_the_same_scene_to_a_later_end(tmp_path):
    short, long_ = _scene(tmp_path, "a.toml", end_time=0.005), _scene(tmp_path, "b.toml", end_time=0.01)
    run_scene(short, tmp_path / "part")
    started = json.loads((tmp_path / "part" / "run.json").read_text())["started"]
    s_res = run_scene(long_, tmp_path / "part", resume=True)
    s_full = run_scene(long_, tmp_path / "full")
    rec = json.loads((tmp_path / "part" / "run.json").read_text())
    assert rec["state"] == "done" and rec["started"] == started and len(rec["resumed"]) == 1
    assert s_res["steps"] == s_full["steps"]
    _assert_same_state(tmp_path / "part", tmp_path / "full")


def test_a_folder_that_is_not_a_run_is_refused_even_with_force(tmp_path):
    out = tmp_path / "home"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    for kw in ({}, {"force": True}, {"resume": True}):
        with pytest.raises(RunFolderError, match="not a keyhole run folder") as exc:
            run_scene(_scene(tmp_path, "a.toml"), out, **kw)
        assert "--force" in str(exc.value) and "--resume" in str(exc.value)
    assert [p.name for p in out.iterdir()] == ["thesis.tex"]


def test_resume_of_an_empty_folder_is_refused(tmp_path):
    with pytest.raises(RunFolderError, match="no run to continue"):
        run_scene(_scene(tmp_path, "a.toml"), tmp_path / "nothing", resume=True)
    assert not (tmp_path / "nothing").exists()


def test_a_failed_run_says_so_in_run_json(tmp_path):
    scene = _scene(tmp_path, "a.toml", extra="")
    text = scene.read_text().replace('kernel = "wendland_c2"', 'kernel = "wendland_c2"\ndt_min = 1.0e-3')
    scene.write_text(text)
    with pytest.raises(Exception):
        run_scene(scene, tmp_path / "out")
    rec = json.loads((tmp_path / "out" / "run.json").read_text())
    assert rec["state"] == "failed" and "dt" in rec["error"]


def _assert_same_state(a: Path, b: Path):
    sa, ma = read_checkpoint(a / "checkpoint.npz")
    sb, mb = read_checkpoint(b / "checkpoint.npz")
    assert sa.keys() == sb.keys()
    for key in sa:
        assert np.array_equal(sa[key], sb[key]), key
    assert ma["stats"] == mb["stats"] and ma["pvd"] == mb["pvd"]
    vtu_a, vtu_b = sorted((a / "frames").glob("*.vtu")), sorted((b / "frames").glob("*.vtu"))
    assert [p.name for p in vtu_a] == [p.name for p in vtu_b]
    assert [p.read_bytes() for p in vtu_a] == [p.read_bytes() for p in vtu_b]


def test_wall_clock_checkpoints_do_not_change_the_results(tmp_path):
    scene = _scene(tmp_path, "a.toml", end_time=0.005)
    run_scene(scene, tmp_path / "plain", checkpoint_wall_s=0.0)
    run_scene(scene, tmp_path / "every_step", checkpoint_wall_s=1e-9)  # one after every step
    _assert_same_state(tmp_path / "plain", tmp_path / "every_step")


def test_a_server_killed_mid_run_resumes_from_its_wall_clock_checkpoint_bit_for_bit(tmp_path):
    """Periodic checkpoints by wall-clock time (--checkpoint-every): SIGKILL after one was
    written, `sph-server --resume`, and the run ends where an undisturbed one ends."""
    # ~4 s of stepping against a checkpoint every 0.3 s: the kill lands mid-run (at 0.03 s
    # the run took 0.43 s and an idle machine finished it before the kill came)
    scene = _scene(tmp_path, "a.toml", end_time=0.3, interval=0.15)  # one frame between
    run_scene(scene, tmp_path / "full")
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "sph_server", str(scene), "--out", str(out)]
    proc = subprocess.Popen(cmd + ["--checkpoint-every", "0.3"], env=ENV,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 200
        while not (out / "checkpoint.npz").exists():
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "no wall-clock checkpoint was written"
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        kill_all(proc)
    assert json.loads((out / "run.json").read_text())["state"] == "running"
    _, meta = read_checkpoint(out / "checkpoint.npz")
    _, meta_full = read_checkpoint(tmp_path / "full" / "checkpoint.npz")
    assert 0 < meta["stats"]["steps"] < meta_full["stats"]["steps"]  # killed mid-run
    res = subprocess.run(cmd + ["--resume"], env=ENV, capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, res.stderr
    assert json.loads((out / "run.json").read_text())["state"] == "done"
    _assert_same_state(out, tmp_path / "full")


def test_a_checkpoint_that_does_not_fit_the_scene_is_named(tmp_path):
    """A checkpoint with a valid checksum that lacks part of the state (an older writer, a
    hand-made file): a CheckpointError naming the file, not a bare KeyError."""
    from sph_server.run.output import _checksum

    scene = _scene(tmp_path, "a.toml")
    out = tmp_path / "out"
    run_scene(scene, out)
    ckpt = out / "checkpoint.npz"
    with np.load(ckpt) as z:
        arrays = {k: z[k] for k in z.files if k not in ("checksum", "rate_a")}
    np.savez(ckpt, checksum=np.frombuffer(_checksum(arrays).encode(), np.uint8), **arrays)
    with pytest.raises(CheckpointError, match=f"{ckpt} does not fit .*rate_a"):
        run_scene(scene, out, resume=True)


def _older_keyhole(monkeypatch, key=("fluid", "density_limits")):
    """Make ``Scene.to_dict`` resolve scenes as a keyhole from before ``key`` existed."""
    from sph_server.base.scene import Scene
    to_dict = Scene.to_dict

    def without(self):
        d = to_dict(self)
        d[key[0]].pop(key[1])
        return d
    monkeypatch.setattr(Scene, "to_dict", without)
    return to_dict


def test_a_run_of_an_older_keyhole_resumes_and_run_json_names_the_added_setting(tmp_path, monkeypatch):
    """A run written before a setting existed (its resolved scene lacks the key) continues
    with this keyhole; run.json records which settings were added at which resume."""
    short, long_ = _scene(tmp_path, "a.toml", end_time=0.005), _scene(tmp_path, "b.toml", end_time=0.01)
    to_dict = _older_keyhole(monkeypatch)
    run_scene(short, tmp_path / "part")
    old = json.loads((tmp_path / "part" / "run.json").read_text())
    monkeypatch.setattr(type(_load(short)), "to_dict", to_dict)  # this keyhole again
    s_res = run_scene(long_, tmp_path / "part", resume=True)
    rec = json.loads((tmp_path / "part" / "run.json").read_text())
    assert rec["state"] == "done" and rec["scene"]["sha256"] != old["scene"]["sha256"]
    assert rec["keys_added"] == [{"resumed": rec["resumed"][-1], "keys": ["fluid.density_limits"]}]
    # the dam break has no exchange window, so the added setting changes nothing: bit for bit
    s_full = run_scene(long_, tmp_path / "full")
    assert s_res["steps"] == s_full["steps"]
    _assert_same_state(tmp_path / "part", tmp_path / "full")


def test_a_run_of_an_older_keyhole_with_another_value_is_still_refused(tmp_path, monkeypatch):
    a, b = _scene(tmp_path, "a.toml"), _scene(tmp_path, "b.toml", end_time=0.02, c0=25.0)
    to_dict = _older_keyhole(monkeypatch)
    run_scene(a, tmp_path / "out")
    monkeypatch.setattr(type(_load(a)), "to_dict", to_dict)
    before = _snapshot(tmp_path / "out")
    with pytest.raises(RunFolderError, match="another scene"):
        run_scene(b, tmp_path / "out", resume=True)
    assert _snapshot(tmp_path / "out") == before


def _load(path):
    from sph_server.base.scene import load_scene
    return load_scene(path)
