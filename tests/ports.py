"""Loopback ports for the servers the tests start (uvicorn, PostgreSQL, SeaweedFS).

A port that the kernel hands out for `bind(0)` lies in its ephemeral range, the same range it
draws from for every outgoing connection, so between our check and the server's own bind a
client socket (a test's HTTP request, a PostgreSQL connection) can take it: a CI run once lost
all its S3 tests to "bind: address already in use" on a SeaweedFS gRPC port. Ports below that
range are only ever taken by a listener that asks for them by number, so we pick from there, at
random (pytest-xdist workers pick at the same time), and check each one binds."""

from __future__ import annotations

import random
import socket
from pathlib import Path

_LOWEST = 10000  # below this lie the well-known and registered services a machine may run


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768  # Linux's default


def _binds(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_ports(n: int, *, paired: int = 0) -> list[int]:
    """`n` distinct ports that bind now; with `paired`, port + paired binds too (SeaweedFS
    puts each service's gRPC listener at its port + 10000)."""
    high = _ephemeral_low() - paired  # every port used, paired ones included, stays below
    rng = random.SystemRandom()
    found: list[int] = []
    for _ in range(10000):
        if len(found) == n:
            return found
        port = rng.randrange(_LOWEST, high) if high - _LOWEST > 1000 else _kernel_port()
        if port in found or port + paired > 65535:
            continue
        if _binds(port) and (not paired or _binds(port + paired)):
            found.append(port)
    raise RuntimeError(f"no {n} free loopback ports")


def free_port() -> int:
    return free_ports(1)[0]


def _kernel_port() -> int:
    # A machine whose ephemeral range starts too low to leave room below it.
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
