"""A free loopback TCP port for the servers the tests start (moto, `ray start`)."""

from __future__ import annotations

import socket


def free_port() -> int:
    """A port nothing listens on now, outside Ray's worker-port range (Ray refuses a --port inside
    10002-19999; for other servers the range makes no difference)."""
    while True:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if not 10002 <= port <= 19999:
            return port
