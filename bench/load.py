"""A bounded load test on loopback: 32 robots uploading and 8 trainers fetching `/mix` for a
fixed time, while a probe measures `/health`. Reports throughput, p50/p99 latency and errors,
then checks that every acknowledged episode is stored.

`winnow serve` runs with its default settings on SQLite + local files (workers: one per CPU),
each robot and trainer with its own key (so per-key rate limits apply as in production). The
targets: zero 5xx, zero "database is locked", zero lost episodes, and /health answering fast
while the workers are saturated. Everything (server, workers and this client) shares this
machine's CPUs.

    .venv/bin/python bench/load.py [--seconds 60] [--robots 32] [--trainers 8]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from serving import KEY, winnow_server  # noqa: E402

from tests.factory import episode_bytes  # noqa: E402


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) * 1000 if values else float("nan")


async def main_async(args: argparse.Namespace, url: str) -> int:
    admin = {"Authorization": f"Bearer {KEY}"}
    async with httpx.AsyncClient(base_url=url, headers=admin, timeout=60) as c:
        robots = [
            (await c.post("/keys", json={"role": "robot", "name": f"robot{i}"})).json()["key"]
            for i in range(args.robots)
        ]
        trainers = [
            (await c.post("/keys", json={"role": "trainer", "name": f"trainer{i}"})).json()["key"]
            for i in range(args.trainers)
        ]
        # Something to mix from the first second.
        for i in range(20):
            await c.post(
                "/episodes",
                content=episode_bytes(100, seed=10_000 + i),
                params={"dataset": f"warm{i % 4}"},
                headers={"Content-Type": "application/octet-stream"},
            )
    stop = time.monotonic() + args.seconds
    lat: dict[str, list[float]] = {"upload": [], "mix": [], "health": []}
    statuses: dict[str, Counter[int]] = {k: Counter() for k in lat}
    locked = 0
    acked: dict[str, str] = {}

    async def robot(i: int, key: str) -> None:
        nonlocal locked
        headers = {"Authorization": f"Bearer {key}", "Content-Type": "application/octet-stream"}
        n = 0
        async with httpx.AsyncClient(base_url=url, headers=headers, timeout=60) as c:
            while time.monotonic() < stop:
                n += 1
                # Unique bytes per upload (a seed per robot and step).
                body = episode_bytes(
                    40 + n % 200, seed=i * 100_000 + n, metadata={"dataset": f"load{i % 8}"}
                )
                t = time.perf_counter()
                r = await c.post("/episodes", content=body)
                lat["upload"].append(time.perf_counter() - t)
                statuses["upload"][r.status_code] += 1
                if "database is locked" in r.text:
                    locked += 1
                if r.status_code in (200, 202):
                    acked[r.json()["id"]] = r.json()["sha256"]
                elif r.status_code == 429:
                    await asyncio.sleep(float(r.headers.get("Retry-After", "1")))

    async def trainer(i: int, key: str) -> None:
        nonlocal locked
        async with httpx.AsyncClient(
            base_url=url, headers={"Authorization": f"Bearer {key}"}, timeout=60
        ) as c:
            while time.monotonic() < stop:
                t = time.perf_counter()
                r = await c.get("/mix", params={"T": "0.5", "n": 1000, "seed": i})
                lat["mix"].append(time.perf_counter() - t)
                statuses["mix"][r.status_code] += 1
                if "database is locked" in r.text:
                    locked += 1
                if r.status_code == 429:
                    await asyncio.sleep(float(r.headers.get("Retry-After", "1")))

    async def probe() -> None:
        async with httpx.AsyncClient(base_url=url, timeout=60) as c:
            while time.monotonic() < stop:
                t = time.perf_counter()
                r = await c.get("/health")
                lat["health"].append(time.perf_counter() - t)
                statuses["health"][r.status_code] += 1
                await asyncio.sleep(0.1)

    t0 = time.perf_counter()
    await asyncio.gather(
        *(robot(i, k) for i, k in enumerate(robots)),
        *(trainer(i, k) for i, k in enumerate(trainers)),
        probe(),
    )
    took = time.perf_counter() - t0

    async with httpx.AsyncClient(base_url=url, headers=admin, timeout=60) as c:
        missing = 0
        for eid, sha in acked.items():
            r = await c.get(f"/episodes/{eid}")
            if r.status_code != 200 or r.json()["sha256"] != sha:
                missing += 1
        queued = (await c.get("/episodes", params={"status": "queued", "limit": 1000})).json()

    print(f"{args.robots} robots, {args.trainers} trainers, {took:.0f} s, {os.cpu_count()} CPUs\n")
    print(f"{'requests':10} {'count':>7} {'per s':>7} {'p50 ms':>8} {'p99 ms':>8}  statuses")
    for kind in ("upload", "mix", "health"):
        v = lat[kind]
        codes = ", ".join(f"{k}: {n}" for k, n in sorted(statuses[kind].items()))
        rate = len(v) / took
        print(f"{kind:10} {len(v):7d} {rate:7.1f} {pct(v, 50):8.1f} {pct(v, 99):8.1f}  {codes}")
    fivexx = sum(n for s in statuses.values() for code, n in s.items() if code >= 500)
    print(
        f"\n5xx: {fivexx}; 'database is locked': {locked}; acknowledged episodes: {len(acked)}, "
        f"missing or wrong: {missing}; still queued for scoring at the end: "
        f"{len(queued['items'])}{'+' if queued['next_cursor'] else ''}"
    )
    return 1 if fivexx or locked or missing else 0


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60)
    ap.add_argument("--robots", type=int, default=32)
    ap.add_argument("--trainers", type=int, default=8)
    args = ap.parse_args()
    scratch = Path(tempfile.mkdtemp(prefix="winnow-bench-", dir=ROOT / "bench"))
    try:
        with winnow_server(scratch / "data") as url:
            return asyncio.run(main_async(args, url))
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
