"""Helpers shared by the node tests (they talk to nodes in other processes over DDS)."""
from __future__ import annotations

import threading


def call(node, srv_type, name, request, timeout=30):
    """Calls a service from a node spun by a background executor; waits on the reply's event, not a sleep."""
    client = node.create_client(srv_type, name)
    assert client.wait_for_service(timeout_sec=30), f"no service {name}"
    future = client.call_async(request)
    done = threading.Event()
    future.add_done_callback(lambda _: done.set())
    assert done.wait(timeout), f"no reply from {name}"
    return future.result()
