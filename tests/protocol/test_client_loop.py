"""The client's side of refusals and of a lost server (R3, R7)."""

import threading
import time

import msgpack
import pytest
import zmq

from protocol.messages import decode
from raytracer_client.client_loop import ClientError, run_client, surface_seed

pytestmark = pytest.mark.timeout(60)


def test_refusal_of_other_version_is_a_clear_client_error():
    ctx = zmq.Context.instance()
    router = ctx.socket(zmq.ROUTER)
    router.setsockopt(zmq.LINGER, 0)
    port = router.bind_to_random_port("tcp://127.0.0.1")

    def fake_server_v2():
        ident, frame = router.recv_multipart()[:2]
        assert decode([frame]).TYPE == "hello"
        router.send_multipart([ident, msgpack.packb({"type": "error", "v": "2.0", "code": "version_mismatch",
                                                     "message": "peer speaks 1.0, this side speaks 2.0"})])

    th = threading.Thread(target=fake_server_v2, daemon=True)
    th.start()
    with pytest.raises(ClientError, match="refused this client.*version_mismatch.*2.0"):
        run_client(f"tcp://127.0.0.1:{port}", peer_timeout_s=5, max_retries=0)
    th.join(5)
    router.close()


def test_absent_server_gives_up_after_retries_with_a_message():
    t0 = time.monotonic()
    with pytest.raises(ClientError, match="2 reconnects failed"):
        run_client("tcp://127.0.0.1:1", peer_timeout_s=0.5, max_retries=2)
    # 3 sessions × 0.5 s + back-off 0.5 + 1.0 s, plus slack
    assert time.monotonic() - t0 < 3 * 0.5 + 1.5 + 2.0


def test_surface_seed_is_a_pure_function_of_seed_and_step():
    assert surface_seed(3, 7) == surface_seed(3, 7)
    assert len({surface_seed(3, k) for k in range(100)}) == 100
    assert surface_seed(3, 7) != surface_seed(4, 7)
