"""Peak memory of one worker process scoring each hostile file of tests/hostile.py.

The API (`winnow serve --workers 0`) receives every file the corpus expects to be accepted;
then, for each queued job, a fresh `winnow worker --once` process scores it and its peak RSS
is read from the kernel (wait4). Baseline, in the same run: the same worker on a valid
1,500-step episode. The stated bound is WINNOW_MAX_CHUNK_BYTES (256 MiB by default) of
decompressed chunk plus the decoded arrays, above the process's idle size.

    .venv/bin/python bench/hostile_memory.py
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from ingest_rate import standard_episode  # noqa: E402
from serving import KEY, winnow_server  # noqa: E402

from tests import hostile  # noqa: E402

HEADERS = {"Authorization": f"Bearer {KEY}", "Content-Type": "application/octet-stream"}


def worker_once(data: Path) -> tuple[float, str]:
    env = {**os.environ, "WINNOW_DATA_DIR": str(data), "WINNOW_LOG_LEVEL": "error"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "service", "worker", "--once"],
        env=env,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
    )
    assert proc.stdout is not None
    out = proc.stdout.read().decode().strip()
    _, _status, usage = os.wait4(proc.pid, 0)
    proc.returncode = 0
    return usage.ru_maxrss / 1024, out  # KiB -> MiB


def main() -> int:
    scratch = Path(tempfile.mkdtemp(prefix="winnow-bench-", dir=ROOT / "bench"))
    data = scratch / "data"
    try:
        cases = [("valid 1,500-step episode (baseline)", standard_episode("ros2", 0), "scored")]
        cases += [(c.name, c.data, c.expect) for c in hostile.corpus() if c.expect != "refused"]
        ids: list[tuple[str, str]] = []
        with (
            winnow_server(data, workers="0") as url,
            httpx.Client(base_url=url, headers=HEADERS, timeout=120) as c,
        ):
            for name, body, _expect in cases:
                r = c.post("/episodes", content=body, params={"dataset": "hostile"})
                r.raise_for_status()
                ids.append((name, r.json()["id"]))
        print(f"{'file':40} {'size':>9} {'worker peak RSS':>16}  outcome")
        sizes = {name: len(body) for name, body, _ in cases}
        for name, _eid in ids:  # jobs are claimed in upload order
            peak, out = worker_once(data)
            print(f"{name:40} {sizes[name] / 2**20:7.2f}M {peak:14.0f}M  {out}")
        with (
            winnow_server(data, workers="0") as url,
            httpx.Client(base_url=url, headers=HEADERS, timeout=60) as c,
        ):
            print()
            for name, eid in ids:
                ep = c.get(f"/episodes/{eid}").json()
                print(f"{name:40} {ep['status']:7} {(ep['error'] or '')[:70]}")
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
