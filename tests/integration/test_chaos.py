"""Chaos (issue 12): a coupled run whose ray-tracer client is SIGKILLed and SIGSTOPped, and
whose server is SIGKILLed and resumed, at random moments (seeded, bounded in number), ends
with results bitwise equal to those of an undisturbed run.

What makes that hold: the server checkpoints after every exchange here
(``output.checkpoint_interval``) and ``sph-server --resume`` continues from the last one bit
for bit; the rays of surface ``step`` are drawn from the seed ``(seed, step)``, so a
replacement client traces the same rays; a hello replaces the old client and the pending
surface is sent again; a stopped client is declared dead after ``--peer-timeout``, and when
it wakes its stale answer is refused (``stale_session``) and it says hello again.

The default run has a small variant (3 exchanges; each kind of fault once); ``-m slow`` runs longer
ones (5 exchanges, 6 disturbances, three seeds):
``python -m pytest -m slow tests/integration/test_chaos.py``.
"""

from __future__ import annotations

import json
import os
import random
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from sph_server.run.output import read_checkpoint

from .helpers import kill_all, start_client, start_server

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "tests" / "data" / "tiny_spot_weld.toml"
SERVER_OPTS = ["--peer-timeout", "2", "--client-wait", "120"]
#: per-exchange wall-clock numbers: not results
TIMING_KEYS = {"trace_s", "exchange_wait_s", "wall_time_s", "wall_s"}


def _scene(tmp_path: Path, n_exchanges: int) -> Path:
    text = TINY.read_text()
    for old, new in [("end_time = 2.0e-4", f"end_time = {n_exchanges}.0e-4"),
                     ("[output]\ninterval = 1.0e-4", "[output]\ninterval = 1.0e-4\ncheckpoint_interval = 1.0e-4")]:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "chaos.toml"
    path.write_text(text)
    return path


def _run_undisturbed(scene: Path, out: Path) -> None:
    server = client = None
    try:
        server, address = start_server([str(scene), "--out", str(out), *SERVER_OPTS])
        client = start_client(address)
        assert server.wait(600) == 0, server.stderr.read()
        assert client.wait(60) == 0, client.stderr.read()
    finally:
        kill_all(server, client)


FAULTS = ("kill_client", "stop_client", "kill_server")


def _run_with_chaos(scene: Path, out: Path, seed: int, disturbances: int, max_wait_s: float,
                    each_once: bool = False) -> list:
    """Run ``scene`` into ``out`` with ``disturbances`` random faults (``each_once``: every
    kind of fault once: the server killed within 0.5 s after a checkpoint exists, then the
    client's in a random order), each after a random 0.2-2.5 s; returns their log."""
    rng = random.Random(seed)
    # each once: the server first (killed after the first checkpoint, so the resume has one
    # to continue from), then the client's two faults in a random order
    plan = ["kill_server"] + rng.sample(FAULTS[:2], 2) if each_once else None
    log = []
    server = client = None

    def start(resume):
        nonlocal server, client
        args = [str(scene), "--out", str(out), *SERVER_OPTS]
        if resume:  # a folder with a run.json is this run's; without one it may hold a .tmp
            args.append("--resume" if (out / "run.json").exists() else "--force")
        server, address = start_server(args)
        client = start_client(address)
        return address

    try:
        address = start(resume=False)
        deadline = time.monotonic() + max_wait_s
        while len(log) < (len(plan) if plan else disturbances):
            time.sleep(rng.uniform(0.2, 2.5))
            if server.poll() is not None:
                break  # the run ended before every fault was used
            action = plan[len(log)] if plan else rng.choice(FAULTS)
            log.append(action)
            if action == "kill_client":
                client.kill()
                client.wait(10)
                client = start_client(address)
            elif action == "stop_client":
                os.kill(client.pid, signal.SIGSTOP)
                time.sleep(rng.uniform(0.5, 4.0))  # often past the server's 2 s peer timeout
                os.kill(client.pid, signal.SIGCONT)
            else:
                if plan:  # the small run: make sure a checkpoint is there to resume from
                    while not (out / "checkpoint.npz").exists() and server.poll() is None:
                        time.sleep(0.02)
                    time.sleep(rng.uniform(0.0, 0.5))
                    if server.poll() is not None:
                        log[-1] += " (too late: the run had ended)"
                        break
                server.kill()
                server.wait(10)
                ckpt = out / "checkpoint.npz"
                log[-1] += f" (checkpoint after exchange {read_checkpoint(ckpt)[1]['runner']['k']})" \
                    if ckpt.exists() else " (before the first checkpoint)"
                client.kill()  # its server is gone; the resumed one listens elsewhere
                client.wait(10)
                address = start(resume=True)
        rc = server.wait(max(deadline - time.monotonic(), 1.0))
        assert rc == 0, f"after {log}: {server.stderr.read()}"
        client.wait(60)
    finally:
        kill_all(server, client)
    return log


def _without_timing(obj):
    if isinstance(obj, dict):
        return {k: _without_timing(v) for k, v in obj.items() if k not in TIMING_KEYS}
    if isinstance(obj, list):
        return [_without_timing(v) for v in obj]
    return obj


def _assert_bitwise_equal(a: Path, b: Path, log) -> None:
    with np.load(a / "final_particles.npz") as za, np.load(b / "final_particles.npz") as zb:
        assert za.files == zb.files
        for key in za.files:
            assert np.array_equal(za[key], zb[key]), (key, log)
    sa, ma = read_checkpoint(a / "checkpoint.npz")
    sb, mb = read_checkpoint(b / "checkpoint.npz")
    assert sa.keys() == sb.keys()
    for key in sa:
        assert np.array_equal(sa[key], sb[key]), (key, log)
    assert _without_timing(ma) == _without_timing(mb), log
    summary_a = json.loads((a / "summary.json").read_text())
    summary_b = json.loads((b / "summary.json").read_text())
    assert _without_timing(summary_a) == _without_timing(summary_b), log
    for sub, pattern in (("frames", "*.vtu"), ("surfaces", "*.stl")):
        fa, fb = sorted((a / sub).glob(pattern)), sorted((b / sub).glob(pattern))
        assert [p.name for p in fa] == [p.name for p in fb], (sub, log)
        for pa, pb in zip(fa, fb):
            assert pa.read_bytes() == pb.read_bytes(), (pa.name, log)
    assert (a / "particles.pvd").read_bytes() == (b / "particles.pvd").read_bytes()
    assert json.loads((b / "run.json").read_text())["state"] == "done"


@pytest.mark.timeout(900)
def test_a_run_under_chaos_ends_bitwise_as_an_undisturbed_one(tmp_path):
    scene = _scene(tmp_path, 3)
    _run_undisturbed(scene, tmp_path / "calm")
    log = _run_with_chaos(scene, tmp_path / "chaos", seed=12, disturbances=3, max_wait_s=600,
                          each_once=True)
    assert log, "no fault was injected"
    print("faults:", log)
    assert log[0].startswith("kill_server (checkpoint after") and len(log) == 3, log
    _assert_bitwise_equal(tmp_path / "calm", tmp_path / "chaos", log)


@pytest.mark.slow
@pytest.mark.timeout(3600)
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_longer_run_under_more_chaos_ends_bitwise_as_an_undisturbed_one(tmp_path, seed):
    scene = _scene(tmp_path, 5)
    _run_undisturbed(scene, tmp_path / "calm")
    log = _run_with_chaos(scene, tmp_path / "chaos", seed=seed, disturbances=6, max_wait_s=1800)
    assert log, "no fault was injected"
    print("faults:", log)
    _assert_bitwise_equal(tmp_path / "calm", tmp_path / "chaos", log)
