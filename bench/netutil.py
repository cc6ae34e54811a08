"""Small network helpers for benchmarks that run their own router."""

from __future__ import annotations

import socket


def free_loopback_endpoint() -> str:
    """A Zenoh endpoint on a currently free loopback TCP port."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"tcp/127.0.0.1:{port}"
