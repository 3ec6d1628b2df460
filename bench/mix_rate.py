"""`/mix` over loopback HTTP vs the course's sampler in-process, on a power-law mix.

Episodes are bulk-inserted into a temporary SQLite database (scored, a share of them flagged),
in power-law datasets. Measured side by side:
- the course's `DataMixer.sample_batch` (multinomial counts, `np.random.choice` without
  replacement, capped at the dataset size — it returns fewer than asked) on in-memory id lists;
- the raw-driver read of the eligible ids (`sqlite3` or `psycopg`, no SQLAlchemy);
- `GET /mix?T=...&n=...` end to end over real HTTP (uvicorn), parsed by the Python client
  (`WinnowClient.mix`, which reads `format=columnar`): the first call after the server starts,
  warm calls, calls with a new seed, `format=json` parsed by `json`, and cold calls right after
  a review and right after an upload (both through the API);
- the mixes beyond sizes, each with a new seed per call (so nothing but the index is cached)
  and then repeated (warm): `group_by=robot_id` (200 robots across the datasets),
  `group_by=session` (a metadata key, read once per dataset), `strategy=weights` (a stored
  set over the datasets) and `budget=` (as many entries as n), against the plain mix with a
  new seed and warm.

    .venv/bin/python bench/mix_rate.py [--episodes 100000] [--datasets 20] [--n 100000]
        [--postgres]
"""

from __future__ import annotations

import argparse
import io
import shutil
import sqlite3
import statistics
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from sqlalchemy import insert

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "clients"))

from serving import KEY, winnow_server  # noqa: E402
from winnow_client import WinnowClient  # noqa: E402

from service.app import prepare  # noqa: E402
from service.config import Settings  # noqa: E402
from service.db.engine import transaction  # noqa: E402
from service.db.models import Episode, EpisodeFlag, EpisodeMetric  # noqa: E402
from service.mcapio.write import write_episode  # noqa: E402
from service.runtime import Runtime  # noqa: E402
from tests import postgres  # noqa: E402


def sizes_power_law(total: int, k: int) -> list[int]:
    raw = 1.0 / np.arange(1, k + 1) ** 1.2
    s = np.maximum(1, np.round(raw / raw.sum() * total)).astype(int)
    return s.tolist()


def populate(rt: Runtime, sizes: list[int], flagged_share: float = 0.15) -> None:
    rng = np.random.default_rng(0)
    i = 0
    for d, size in enumerate(sizes):
        name = f"ds{d:02d}"
        for lo in range(0, size, 20000):
            eps, mets, flags = [], [], []
            for _ in range(min(20000, size - lo)):
                eid = f"{i:032x}"
                eps.append(
                    {
                        "id": eid,
                        "sha256": f"{i:064x}",
                        "size_bytes": 1,
                        "dataset": name,
                        "task": f"task{i % 7}",
                        "embodiment": "e",
                        "robot_id": f"r{(i * 7919) % 200}",
                        "extra": {"session": f"s{i % 12}"},
                        "status": "scored",
                        "success": True,
                        "length": 100.0,  # the metric below, as the worker copies it
                    }
                )
                mets.append(
                    {
                        "episode_id": eid,
                        "name": "length",
                        "value": 100.0,
                        "scorer": "core",
                        "scorer_version": "2.p1",
                        "dataset": name,
                    }
                )
                if rng.random() < flagged_share:
                    flags.append(
                        {
                            "episode_id": eid,
                            "reason": "too_short",
                            "value": 3.0,
                            "threshold": 10.0,
                            "detail": "",
                            "scorer": "core",
                            "scorer_version": "2.p1",
                        }
                    )
                i += 1
            with transaction(rt.factory) as s:
                s.execute(insert(Episode), eps)
                s.execute(insert(EpisodeMetric), mets)
                if flags:
                    s.execute(insert(EpisodeFlag), flags)


def tiny_episode(seed: int) -> bytes:
    """A small real MCAP for the largest dataset: the write a cold /mix follows."""
    rng = np.random.default_rng(1000 + seed)
    buf = io.BytesIO()
    write_episode(
        buf,
        actions=rng.normal(0, 0.1, (50, 7)),
        times_ns=(np.arange(50) * 20_000_000).astype(np.int64),
        metadata={"dataset": "ds00", "task": "task0", "embodiment": "e", "success": "true"},
    )
    return buf.getvalue()


def course_sample(datasets: list[list[str]], weights: np.ndarray, n: int) -> list[str]:
    batch: list[str] = []
    counts = np.random.multinomial(n, weights)
    for ds, k in zip(datasets, counts, strict=True):
        if k > 0:
            idx = np.random.choice(len(ds), min(k, len(ds)), replace=False)
            batch.extend(ds[j] for j in idx)
    np.random.shuffle(batch)
    return batch


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=100_000)
    ap.add_argument("--datasets", type=int, default=20)
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--T", type=float, default=2.0)
    ap.add_argument(
        "--postgres", action="store_true", help="a throwaway PostgreSQL 15 cluster, not SQLite"
    )
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="winnow-bench-", dir=ROOT / "bench"))
    with ExitStack() as stack:
        database_url = None
        if args.postgres:
            cluster = stack.enter_context(postgres.cluster(fsync=True))
            if cluster is None:
                raise SystemExit("--postgres needs the PostgreSQL server binaries")
            database_url = cluster.new_database()
        return run(args, tmp, database_url)


def raw_eligible_ids(tmp: Path, database_url: str | None) -> list[tuple[str, str]]:
    sql = (
        "SELECT e.id, e.dataset FROM episodes e WHERE e.status = 'scored' AND NOT EXISTS "
        "(SELECT 1 FROM episode_flags f WHERE f.episode_id = e.id) ORDER BY e.dataset, e.id"
    )
    if database_url is None:
        con = sqlite3.connect(tmp / "winnow.db")
        try:
            return con.execute(sql).fetchall()
        finally:
            con.close()
    import psycopg

    with psycopg.connect(database_url.replace("+psycopg", "")) as pg:
        return pg.execute(sql).fetchall()


def run(args: argparse.Namespace, tmp: Path, database_url: str | None) -> int:
    backend = {} if database_url is None else {"database_url": database_url}
    try:
        settings = Settings(data_dir=tmp, workers=0, bootstrap_admin_key=KEY, **backend)
        rt = Runtime.open(settings)
        prepare(rt)
        sizes = sizes_power_law(args.episodes, args.datasets)
        t0 = time.perf_counter()
        populate(rt, sizes)
        rt.close()
        print(
            f"{sum(sizes):,} episodes in {len(sizes)} power-law datasets "
            f"(largest {sizes[0]:,}, smallest {sizes[-1]:,}); populated in "
            f"{time.perf_counter() - t0:.0f} s; n = {args.n:,}, T = {args.T}; "
            f"{'PostgreSQL' if database_url else 'SQLite'}"
        )

        t0 = time.perf_counter()
        rows = raw_eligible_ids(tmp, database_url)
        raw_read = time.perf_counter() - t0
        by: dict[str, list[str]] = {}
        for eid, ds in rows:
            by.setdefault(ds, []).append(eid)
        lists = [by[k] for k in sorted(by)]
        n_i = np.array([len(x) for x in lists], dtype=float)
        w = n_i ** (1 / args.T) / np.sum(n_i ** (1 / args.T))
        t0 = time.perf_counter()
        got = course_sample(lists, w, args.n)
        course_s = time.perf_counter() - t0

        with (
            winnow_server(tmp, workers="0", **backend) as url,
            WinnowClient(url, KEY, timeout=600) as c,
            httpx.Client(base_url=url, headers={"Authorization": f"Bearer {KEY}"}) as h,
        ):
            ask = {"T": args.T, "n": args.n, "seed": 7}

            def timed(**extra: object) -> tuple[float, Any]:
                t0 = time.perf_counter()
                m = c.mix(**{**ask, **extra})
                return time.perf_counter() - t0, m

            first, m = timed()  # waits for the index the server preloads at start
            warm = [timed()[0] for _ in range(5)]
            fresh_seed = [timed(seed=100 + i)[0] for i in range(3)]
            h.put(
                "/weight-sets/bench",
                json={"weights": {f"ds{d:02d}": 1.0 + d % 3 for d in range(len(sizes))}},
            ).raise_for_status()
            plain = {"n": args.n, "seed": 7}
            eligible = int(m["datasets"] and sum(d["eligible"] for d in m["datasets"].values()))
            beyond = {
                "group_by=robot_id": {**plain, "strategy": "uniform", "group_by": "robot_id"},
                "group_by=session (metadata)": {
                    **plain,
                    "strategy": "uniform",
                    "group_by": "session",
                },
                "strategy=weights": {**plain, "strategy": "weights", "weight_set": "bench"},
                "budget": {**plain, "strategy": "uniform", "budget": args.n / eligible},
            }
            beyond_times: dict[str, tuple[list[float], list[float]]] = {}
            for label, params in beyond.items():

                def call(params: dict[str, Any] = params, **extra: object) -> float:
                    t0 = time.perf_counter()
                    got = c.mix(**{**params, **extra})
                    assert got["n"] > 0
                    return time.perf_counter() - t0

                seeded = [call(seed=500 + i) for i in range(3)]
                repeated = [call() for _ in range(3)]
                beyond_times[label] = (seeded, repeated)
            as_json = []
            for _ in range(2):
                t0 = time.perf_counter()
                doc = h.get("/mix", params=ask, timeout=600).json()
                as_json.append(time.perf_counter() - t0)
            assert doc["entries"] == m["entries"], "columnar and JSON manifests differ"
            after_review, after_upload = [], []
            victims = [e["episode_id"] for e in m["entries"] if e["dataset"] == "ds00"][:3]
            for i, eid in enumerate(victims):
                h.post(f"/episodes/{eid}/review", json={"verdict": "drop"}).raise_for_status()
                after_review.append(timed()[0])
                r = h.post(
                    "/episodes",
                    content=tiny_episode(i),
                    headers={"Content-Type": "application/octet-stream"},
                )
                r.raise_for_status()
                after_upload.append(timed()[0])
        # A restart: the server saved its index on the way out and reads it back.
        with (
            winnow_server(tmp, workers="0", **backend) as url,
            WinnowClient(url, KEY, timeout=600) as c,
        ):
            t0 = time.perf_counter()
            again = c.mix(**ask)
            restart = time.perf_counter() - t0
        assert again["n"] == args.n
        assert m["n"] == args.n
        ms = [f"{t * 1000:.0f}" for t in (first, *warm)]
        print(
            f"course sampler in-process: {course_s * 1000:8.0f} ms, returned "
            f"{len(got):,} of {args.n:,} ({1 - len(got) / args.n:.1%} short)"
        )
        print(f"raw-driver eligible-id read: {raw_read * 1000:6.0f} ms ({len(rows):,} ids)")
        print(f"winnow GET /mix, client-parsed (columnar), first then warm: {', '.join(ms)} ms")
        print(
            "  new seed each time (nothing cached but the index): "
            + ", ".join(f"{t * 1000:.0f}" for t in fresh_seed)
            + " ms"
        )
        print("  format=json parsed by json: " + ", ".join(f"{t * 1000:.0f}" for t in as_json))
        print("  right after a review: " + ", ".join(f"{t * 1000:.0f}" for t in after_review))
        print("  right after an upload: " + ", ".join(f"{t * 1000:.0f}" for t in after_upload))
        print(
            f"  first after a restart (the saved index + the changes since): {restart * 1000:.0f}"
        )
        for label, (seeded, repeated) in beyond_times.items():
            print(
                f"{label}: new seed {', '.join(f'{t * 1000:.0f}' for t in seeded)} ms "
                f"({min(seeded) / min(fresh_seed):.2f}x the plain new-seed mix), warm "
                f"{', '.join(f'{t * 1000:.0f}' for t in repeated)} ms "
                f"({min(repeated) / min(warm):.2f}x the plain warm mix; target 1.5x)"
            )
        cold = statistics.median(after_review + after_upload)
        print(
            f"warm /mix / course sampler: {min(warm) / course_s:.2f}x (target 0.5x); "
            f"new-seed /mix / course sampler: {min(fresh_seed) / course_s:.2f}x; "
            f"cold /mix (median after a write) / raw read: {cold / raw_read:.2f}x (target 2x); "
            f"first /mix after start / raw read: {first / raw_read:.2f}x; "
            f"after a restart: {restart / raw_read:.2f}x"
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
