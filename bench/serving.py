"""Start a real `winnow serve` for a benchmark and wait until it answers /health."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
KEY = "bench-admin-key-0123456789abcdef"

sys.path.insert(0, str(ROOT))
from tests.ports import free_port  # noqa: E402


def wait_healthy(url: str, proc: subprocess.Popen[bytes], timeout_s: float = 60) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError("server exited during start")
        try:
            if httpx.get(url + "/health", timeout=1).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    raise RuntimeError("server did not start")


def server_env(data_dir: Path, **settings: str) -> dict[str, str]:
    """The environment of a benchmark's `winnow serve`: `settings` become WINNOW_* variables."""
    env = {
        **os.environ,
        "WINNOW_DATA_DIR": str(data_dir),
        "WINNOW_BOOTSTRAP_ADMIN_KEY": KEY,
        "WINNOW_LOG_LEVEL": "warning",
    }
    env.update({f"WINNOW_{k.upper()}": v for k, v in settings.items()})
    return env


def wait_drained(client: httpx.Client, timeout_s: float = 900) -> None:
    """Until no episode is queued or scoring; a one-row poll, so measuring costs little."""
    deadline = time.monotonic() + timeout_s
    while client.get("/episodes", params={"status": "queued,scoring", "limit": 1}).json()["items"]:
        if time.monotonic() > deadline:
            raise RuntimeError("episodes not scored in time")
        time.sleep(0.1)


@contextmanager
def winnow_server(data_dir: Path, **settings: str) -> Iterator[str]:
    """Yields the base URL; `settings` become WINNOW_* variables."""
    with winnow_process(data_dir, **settings) as (url, _proc):
        yield url


@contextmanager
def winnow_process(
    data_dir: Path, start_s: float = 60, stop_s: float = 30, **settings: str
) -> Iterator[tuple[str, subprocess.Popen[bytes]]]:
    """`winnow_server`, yielding the process too (its pid, for its memory)."""
    port = free_port()
    env = server_env(data_dir, **settings)
    proc = subprocess.Popen(
        [sys.executable, "-m", "service", "serve", "--port", str(port)],
        env=env,
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(url, proc, start_s)
        yield url, proc
    finally:
        proc.terminate()
        proc.wait(stop_s)
