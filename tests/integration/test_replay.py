"""Server and client as separate OS processes over loopback (issue 2: replay; R1-style)."""

import time

import numpy as np
import pytest

from .helpers import kill_all, make_replay_dir, start_client, start_server

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]


def _run_replay(tmp_path, name, kill_after=None):
    rep = make_replay_dir(tmp_path / "replay")
    out = tmp_path / name
    server = client = client2 = None
    try:
        server, address = start_server(["--replay", str(rep), "--out", str(out), "--peer-timeout", "5"])
        if kill_after is None:
            client = start_client(address)
        else:
            client = start_client(address)
            deadline = time.monotonic() + 120
            while not (out / f"intensity_{kill_after:04d}.npy").exists():
                assert time.monotonic() < deadline and client.poll() is None, client.stderr.read() if client.poll() is not None else "timeout"
                time.sleep(0.02)
            client.kill()  # dies mid-run, SIGKILL
            client.wait()
            client2 = start_client(address)
        assert server.wait(180) == 0, server.stderr.read()
        last = client2 or client
        assert last.wait(60) == 0, last.stderr.read()
        return [np.load(out / f"intensity_{k:04d}.npy") for k in range(4)], out
    finally:
        kill_all(server, client, client2)


def test_replay_completes_and_killed_client_is_replaced_with_identical_intensities(tmp_path):
    straight, out = _run_replay(tmp_path, "straight")
    assert all(a.shape == (2 * 23 * 23,) and a.dtype == np.float32 for a in straight)
    assert all(a.sum() > 0 for a in straight)
    import json
    summary = json.loads((out / "replay_summary.json").read_text())
    assert summary["steps"] == 4
    for rec in summary["exchanges"]:
        total = rec["absorbed_W"] + rec["escaped_W"] + rec["lost_W"]
        assert abs(total - rec["incident_W"]) <= 1e-9 * rec["incident_W"]
    interrupted, out2 = _run_replay(tmp_path, "interrupted", kill_after=1)
    summary2 = json.loads((out2 / "replay_summary.json").read_text())
    assert summary2["clients_seen"] == 2
    for a, b in zip(straight, interrupted):
        assert a.tobytes() == b.tobytes()
