"""Export of a 1,000-episode stored manifest (the standard episode, no cameras) to LeRobot
v3.0, v2.1 and robomimic HDF5: episodes per second and peak memory of the worker that runs the
export job, next to reading the same MCAP files with the mcap library alone (its reader and
ROS 2 decoder factory, each topic into a numpy array: no writing at all), measured side by
side in this run, each in a fresh process.

The standard episode: 1,500 steps at 50 Hz, a 7-dim action and a 14-dim state, ROS 2 (CDR),
zstd chunks (bench/ingest_rate.py).

    .venv/bin/python bench/export_rate.py [--episodes 1000] [--formats lerobot-v3,lerobot-v2.1,hdf5]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

KEY = "bench-export-admin-key-0123456789"

LIBRARY = """
import sys, time, io
from pathlib import Path
sys.path.insert(0, {bench!r})
from ingest_rate import library_decode
files = sorted(Path({folder!r}).glob("*.mcap"))
t = time.perf_counter()
for p in files:
    library_decode(p.read_bytes(), "ros2")
print(time.perf_counter() - t)
"""


# Runs a module or code as __main__ and reports its own peak RSS: VmHWM, the high-water mark of
# this process's memory since its exec (getrusage's ru_maxrss is inherited across fork and
# exec on Linux, so a child would report the bench's own peak).
PEAK = """
import runpy, sys
what, sys.argv = sys.argv[1], sys.argv[1:]
try:
    runpy.run_module(what, run_name="__main__") if what == "service" else exec(what)
except SystemExit:
    pass
hwm = [ln for ln in open("/proc/self/status") if ln.startswith("VmHWM")][0].split()[1]
print("PEAK_KIB", hwm, file=sys.stderr)
"""


def child(args: list[str], env: dict[str, str] | None = None) -> tuple[str, float]:
    """(stdout, peak RSS in MiB) of a fresh process."""
    done = subprocess.run(
        [sys.executable, "-c", PEAK, *args], check=True, capture_output=True, text=True, env=env
    )
    peak = next(ln for ln in done.stderr.splitlines() if ln.startswith("PEAK_KIB"))
    return done.stdout, int(peak.split()[1]) / 1024


def populate(data_dir: Path, folder: Path, n: int) -> str:
    """n standard episodes uploaded, scored and stored as one manifest; returns its id."""
    from fastapi.testclient import TestClient
    from ingest_rate import standard_episode

    from service.app import create_app, prepare
    from service.config import Settings
    from service.jobs.worker import Worker
    from service.runtime import Runtime
    from service.scoring.registry import load_scorers

    settings = Settings(data_dir=data_dir, workers=0, bootstrap_admin_key=KEY)
    rt = Runtime.open(settings)
    prepare(rt)
    try:
        with TestClient(create_app(settings, runtime=rt)) as api:
            api.headers["Authorization"] = f"Bearer {KEY}"
            for i in range(n):
                data = standard_episode("ros2", i)
                (folder / f"{i:05d}.mcap").write_bytes(data)
                r = api.post(
                    "/episodes", content=data, headers={"Content-Type": "application/octet-stream"}
                )
                r.raise_for_status()
            Worker(settings, rt.factory, rt.blobs, load_scorers()).run(until_empty=True)
            # Keep them all (some synthetic episodes get flagged): every one is in the mix once.
            keep = {"filter": {"dataset": ["bench_ros2"]}, "verdict": "keep", "note": "bench"}
            api.post("/episodes/bulk-review", json=keep).raise_for_status()
            mix = api.post("/mixes", params={"n": n, "strategy": "uniform", "seed": 1})
            mix.raise_for_status()
            assert len({e["episode_id"] for e in mix.json()["entries"]}) == n
            return str(mix.json()["id"])
    finally:
        rt.close()


def queue_export(data_dir: Path, mix_id: str, fmt: str) -> str:
    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.config import Settings
    from service.runtime import Runtime

    settings = Settings(data_dir=data_dir, workers=0)
    rt = Runtime.open(settings)
    try:
        with TestClient(create_app(settings, runtime=rt)) as api:
            api.headers["Authorization"] = f"Bearer {KEY}"
            r = api.post(f"/mixes/{mix_id}/exports", json={"format": fmt, "trim": False})
            r.raise_for_status()
            return str(r.json()["id"])
    finally:
        rt.close()


def export_state(data_dir: Path, export_id: str) -> tuple[dict[str, Any], float]:
    """The export, and how long its job ran (the worker's own clock: no process start)."""
    from service.config import Settings
    from service.db.engine import reading
    from service.exports import repository, service
    from service.jobs import queue
    from service.runtime import Runtime

    rt = Runtime.open(Settings(data_dir=data_dir, workers=0))
    try:
        with reading(rt.factory) as s:
            row = repository.get(s, export_id)
            assert row is not None and row.job_id is not None
            job = queue.get(s, row.job_id)
            assert job is not None and job.duration_s is not None
            seconds = float(job.duration_s)
        return service.one(rt, export_id).model_dump(mode="json"), seconds
    finally:
        rt.close()


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--formats", default="lerobot-v3,lerobot-v2.1,hdf5")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="winnow-bench-export-") as t:
        tmp = Path(t)
        folder = tmp / "files"
        folder.mkdir()
        data_dir = tmp / "data"
        t0 = time.perf_counter()
        mix_id = populate(data_dir, folder, args.episodes)
        print(f"{args.episodes} standard episodes uploaded, scored and stored as {mix_id} "
              f"in {time.perf_counter() - t0:.0f} s")  # fmt: skip
        script = LIBRARY.format(bench=str(ROOT / "bench"), folder=str(folder))
        out, lib_rss = child([script])
        lib_s = float(out.strip())
        lib_rate = args.episodes / lib_s
        print(f"baseline, the mcap library reading the files: {lib_rate:7.1f} episodes/s "
              f"({lib_s:.1f} s), peak RSS {lib_rss:.0f} MiB")  # fmt: skip
        env = {**os.environ, "WINNOW_DATA_DIR": str(data_dir)}
        for fmt in args.formats.split(","):
            export_id = queue_export(data_dir, mix_id, fmt)
            _, rss = child(["service", "worker", "--until-empty"], env=env)
            state, elapsed = export_state(data_dir, export_id)
            assert state["state"] == "done", state
            report = state["report"]
            assert isinstance(report, dict) and report["episodes"] == args.episodes, report
            size = int(state["size_bytes"] or 0) / 2**20
            rate = args.episodes / elapsed
            print(f"Winnow export to {fmt:<12}: {rate:7.1f} episodes/s ({elapsed:.1f} s, "
                  f"{rate / lib_rate:.2f}x the library's read-only rate), peak RSS {rss:.0f} MiB, "
                  f"archive {size:.0f} MiB")  # fmt: skip
        print(json.dumps({"episodes": args.episodes, "library_eps": round(lib_rate, 1)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
