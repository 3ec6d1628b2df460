"""A /metrics scrape's database work at 10^6 jobs: the tallies the triggers keep (migration
0020: folded totals plus the deltas appended since) next to the scan the scrape ran before
(GROUP BY over jobs and episodes, a sum of stored bytes, the scoring histogram by CASE over
every done job), measured side by side on one database. Also what the triggers cost the
writers: bulk-inserting the same rows with them and with them dropped.

Episodes and jobs are bulk-inserted straight in SQL (scored episodes, one done score job each
with a duration, a few queued and failed), into a temporary SQLite database, or PostgreSQL
with --database-url.

    .venv/bin/python bench/metrics_scrape.py [--episodes 1000000] [--database-url URL]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from sqlalchemy import case, func, insert, select, text

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from service.config import Settings  # noqa: E402
from service.db.engine import reading, transaction  # noqa: E402
from service.db.models import Episode, Job  # noqa: E402
from service.observability.metrics import SCORING_BUCKETS, _DatabaseCollector  # noqa: E402
from service.observability.tallies import fold  # noqa: E402
from service.runtime import Runtime  # noqa: E402

BATCH = 20_000


def load(rt: Runtime, n: int, start: int = 0) -> float:
    """Insert n episodes with one job each; returns the seconds it took."""
    rng = np.random.default_rng(start)
    t0 = time.perf_counter()
    for lo in range(start, start + n, BATCH):
        hi = min(lo + BATCH, start + n)
        eps = [
            {"id": f"{i:032x}", "sha256": f"{i:064x}", "size_bytes": 40_000 + i % 997,
             "dataset": f"ds{i % 20:02d}", "status": "scored"}
            for i in range(lo, hi)
        ]  # fmt: skip
        states = rng.choice(["done", "queued", "failed"], hi - lo, p=[0.98, 0.01, 0.01])
        durations = rng.gamma(2.0, 0.05, hi - lo)
        jobs = [
            {"episode_id": f"{i:032x}", "kind": "score", "state": str(st),
             "duration_s": float(d) if st == "done" else None}
            for i, st, d in zip(range(lo, hi), states, durations, strict=True)
        ]  # fmt: skip
        with transaction(rt.factory) as s:
            s.execute(insert(Episode), eps)
            s.execute(insert(Job), jobs)
    return time.perf_counter() - t0


def scan(rt: Runtime) -> None:
    """The scrape's queries before migration 0020 (the baseline)."""
    with reading(rt.factory) as s:
        list(s.execute(select(Job.state, func.count()).group_by(Job.state)))
        list(s.execute(select(Episode.status, func.count()).group_by(Episode.status)))
        s.scalar(select(func.coalesce(func.sum(Episode.size_bytes), 0)))
        done = (Job.state == "done") & (Job.kind == "score")
        cols = [func.sum(case((done & (Job.duration_s <= b), 1), else_=0)) for b in SCORING_BUCKETS]
        s.execute(
            select(
                func.sum(case((done, 1), else_=0)),
                func.coalesce(func.sum(case((done, Job.duration_s), else_=0.0)), 0.0),
                *cols,
            )
        ).one()


def timed(fn: object, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()  # type: ignore[operator]
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def drop_triggers(rt: Runtime) -> None:
    with transaction(rt.factory) as s:
        if s.get_bind().dialect.name == "postgresql":
            for table in ("jobs", "episodes"):
                s.execute(text(f"DROP TRIGGER tally_{table} ON {table}"))
        else:
            for table in ("jobs", "episodes"):
                for event in ("insert", "update", "delete"):
                    s.execute(text(f"DROP TRIGGER tally_{table}_{event}"))


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--episodes", type=int, default=1_000_000)
    ap.add_argument("--database-url", default="")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        settings = Settings(data_dir=Path(d) / "data", workers=0, database_url=args.database_url)
        rt = Runtime.open(settings)
        from service.app import prepare

        prepare(rt)
        n = args.episodes
        with_triggers = load(rt, n)
        # The loader's deltas folded once, as the first scrape after them would (timed).
        t = time.perf_counter()
        with transaction(rt.factory) as s:
            fold(s)
        folded = time.perf_counter() - t
        collector = _DatabaseCollector(rt.factory)
        scrape = timed(lambda: list(collector.collect()), args.repeat)
        baseline = timed(lambda: scan(rt), args.repeat)
        print(f"{n} episodes and {n} jobs on {rt.engine.dialect.name}")
        print(f"scrape, the scan before 0020 (baseline): {baseline * 1e3:.1f} ms")
        print(f"scrape, tallies kept by triggers: {scrape * 1e3:.2f} ms "
              f"({baseline / scrape:.0f}x faster)")  # fmt: skip
        # The writers' side: the same rows again, with the triggers and without them.
        k = min(n, 100_000)
        again = load(rt, k, start=n)
        drop_triggers(rt)
        bare = load(rt, k, start=n + k)
        print(f"bulk insert of {k} episodes + jobs: {again:.2f} s with the triggers, "
              f"{bare:.2f} s without ({again / bare:.2f}x)")  # fmt: skip
        print(f"(loading the first {n}, with the triggers: {with_triggers:.1f} s; folding "
              f"their deltas once: {folded:.1f} s)")  # fmt: skip
        rt.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
