"""A throwaway PostgreSQL cluster for the test session: initdb into a temp dir, run as the
`postgres` user (PostgreSQL refuses to run as root), one fresh database per test."""

from __future__ import annotations

import glob
import itertools
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from tests.ports import free_port

_counter = itertools.count()


def _bin_dir() -> Path | None:
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    return Path(found[-1]).parent if found else None


def _as_postgres() -> list[str]:
    return ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []


class Cluster:
    def __init__(self, bin_dir: Path, root: Path, port: int) -> None:
        self.bin_dir, self.root, self.port = bin_dir, root, port

    def url(self, database: str) -> str:
        return f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/{database}"

    def new_database(self) -> str:
        name = f"winnow_test_{os.getpid()}_{next(_counter)}"
        subprocess.run(
            [
                *_as_postgres(),
                str(self.bin_dir / "createdb"),
                "-h",
                "127.0.0.1",
                "-p",
                str(self.port),
                "-U",
                "postgres",
                name,
            ],
            check=True,
            capture_output=True,
            timeout=60,
        )
        return self.url(name)


@contextmanager
def cluster(*, fsync: bool = False) -> Iterator[Cluster | None]:
    """None when no PostgreSQL binaries are installed. Tests run without fsync (nothing there
    must survive a power cut); benchmarks pass fsync=True to measure real commits."""
    bin_dir = _bin_dir()
    if bin_dir is None:
        yield None
        return
    root = Path(tempfile.mkdtemp(prefix="winnow-pg-"))
    data = root / "data"
    data.mkdir()
    if os.geteuid() == 0:
        shutil.chown(root, "postgres")
        shutil.chown(data, "postgres")
    run = [*_as_postgres()]
    subprocess.run(
        [
            *run,
            str(bin_dir / "initdb"),
            "-D",
            str(data),
            "-A",
            "trust",
            "-U",
            "postgres",
            "--no-sync",
        ],
        check=True,
        capture_output=True,
        timeout=120,
    )
    # Another listener can take the port between our check and the postmaster's bind: then
    # it is started again on another.
    for _ in range(4):
        port = free_port()
        options = f"-p {port} -k {root} -c listen_addresses=127.0.0.1"
        started = subprocess.run(
            [
                *run,
                str(bin_dir / "pg_ctl"),
                "-D",
                str(data),
                "-w",
                "-l",
                str(root / "log"),
                "-o",
                f"{options} -c fsync={'on' * fsync or 'off'}",
                "start",
            ],
            check=False,
            capture_output=True,
            timeout=120,
        )
        if started.returncode == 0:
            break
        if "could not bind" not in (root / "log").read_text(errors="replace"):
            raise RuntimeError(f"PostgreSQL did not start: {started.stderr.decode()[-2000:]}")
    else:
        raise RuntimeError("PostgreSQL lost a race for its port four times running")
    try:
        deadline = time.monotonic() + 30
        while True:
            ready = subprocess.run(
                [str(bin_dir / "pg_isready"), "-h", "127.0.0.1", "-p", str(port)],
                capture_output=True,
                check=False,
            )
            if ready.returncode == 0:
                break
            if time.monotonic() > deadline:
                raise RuntimeError("PostgreSQL did not start")
            time.sleep(0.1)
        yield Cluster(bin_dir, root, port)
    finally:
        subprocess.run(
            [*run, str(bin_dir / "pg_ctl"), "-D", str(data), "-m", "immediate", "stop"],
            capture_output=True,
            check=False,
            timeout=120,
        )
        shutil.rmtree(root, ignore_errors=True)
