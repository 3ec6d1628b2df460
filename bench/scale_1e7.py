"""Winnow on PostgreSQL at 10^6 and 10^7 episodes: a bulk loader, then the reads that scale.

The loader writes rows straight into a throwaway PostgreSQL cluster with COPY (not 10^7
uploads): scored episodes in 20 power-law datasets, their `length` and `jerk_per_s3`
metrics, a `too_short` flag on 15 %, and one finished scoring job each. The /metrics
triggers are switched off while it copies and the loaded totals are added to the tallies
once, the first eligibility row is moved on, then the tables are analysed. (Triggers, foreign
keys' included, are off for the loading session: `session_replication_role = replica`.)

At each size a fresh `winnow serve` (no saved index, workers 0) is measured over loopback
HTTP:
- the raw-driver read of the eligible ids (psycopg, no SQLAlchemy): the baseline;
- the index's full load in process, as aggregated columns (what a fresh server does) and
  through the driver's rows;
- the first `/mix` (the index built from the database), then warm, with a new seed, and the
  first after a review (a write);
- the dataset report of the largest dataset, a flagged page, `/metrics`;
- the server's resident memory before and after its index is built, its peak while building
  it, and the connections it holds.

    .venv/bin/python bench/scale_1e7.py [--sizes 1000000,10000000] [--n 100000]
"""

from __future__ import annotations

import argparse
import io
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "clients"))

from serving import KEY, winnow_process  # noqa: E402
from winnow_client import WinnowClient  # noqa: E402

from service.app import prepare  # noqa: E402
from service.config import Settings  # noqa: E402
from service.runtime import Runtime  # noqa: E402
from tests import postgres  # noqa: E402

DATASETS = 20
FLAGGED = 0.15
BATCH = 200_000
BUCKETS = (0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 300.0)  # /metrics' buckets


def shares(k: int) -> np.ndarray:
    raw = 1.0 / np.arange(1, k + 1) ** 1.2
    return raw / raw.sum()


def _copy(cur: Any, table: str, columns: str, lines: list[str]) -> None:
    with cur.copy(f"COPY {table} ({columns}) FROM STDIN") as copy:
        copy.write("".join(lines))


def load(dsn: str, lo: int, hi: int) -> dict[str, float]:
    """Rows lo..hi-1; returns what the tallies gain."""
    import psycopg

    from service.db.generation import STRIPES

    gained: dict[str, float] = {}
    p = shares(DATASETS)
    with psycopg.connect(dsn, autocommit=False) as conn, conn.cursor() as cur:
        # The rows' stamp: the next value of the first eligibility row, as a bump would take
        # it (service/db/generation.py), committed with them.
        cur.execute(
            f"UPDATE counters SET value = (value / {STRIPES} + 1) * {STRIPES} "
            "WHERE name = 'eligibility' RETURNING value"
        )
        seq = cur.fetchone()[0]
        # No triggers while copying: neither the /metrics tallies' (added once below) nor the
        # foreign keys' per-row checks (the loader writes each episode before its rows).
        cur.execute("SET session_replication_role = replica")
        for start in range(lo, hi, BATCH):
            stop = min(hi, start + BATCH)
            rng = np.random.default_rng(start)
            n = stop - start
            ds = rng.choice(DATASETS, n, p=p)
            lengths = rng.gamma(20.0, 1.0, n).round(2)
            jerks = rng.gamma(4.0, 0.5, n).round(4)
            flagged = rng.random(n) < FLAGGED
            durations = rng.gamma(2.0, 0.02, n).round(4)
            sizes = 100_000 + rng.integers(0, 50_000, n)
            eps, mets, flags, jobs = [], [], [], []
            for j in range(n):
                i = start + j
                eid = f"{i:032x}"
                d = f"ds{int(ds[j]):02d}"
                extra = json.dumps({"session": f"s{i % 12}"})
                eps.append(
                    f"{eid}\t{i:064x}\t{int(sizes[j])}\t{d}\ttask{i % 7}\tfranka\tr{i % 200}\t"
                    f"\\N\t{extra}\tscored\t2026-12-01 00:00:00\t2026-12-01 00:00:01\t{seq}\tt\t0\t"
                    f"{lengths[j]}\t{jerks[j]}\t{lengths[j] / 50}\n"
                )
                mets.append(f"{eid}\tlength\t{lengths[j]}\tcore\t4.p1\t{d}\n")
                mets.append(f"{eid}\tjerk_per_s3\t{jerks[j]}\tcore\t4.p1\t{d}\n")
                if flagged[j]:
                    flags.append(f"{eid}\ttoo_short\t3\t10\t\tcore\t4.p1\n")
                jobs.append(
                    f"{eid}\tscore\tdone\t1\t3\t2026-12-01 00:00:00\t2026-12-01 00:00:00\t"
                    f"{durations[j]}\n"
                )
            _copy(cur, "episodes", "id, sha256, size_bytes, dataset, task, embodiment, robot_id, "
                  "operator, extra, status, created_at, scored_at, change_seq, success, cameras, "
                  "length, jerk, duration",
                  eps)  # fmt: skip
            _copy(cur, "episode_metrics", "episode_id, name, value, scorer, scorer_version, "
                  "dataset", mets)  # fmt: skip
            _copy(cur, "episode_flags", "episode_id, reason, value, threshold, detail, scorer, "
                  "scorer_version", flags)  # fmt: skip
            _copy(cur, "jobs", "episode_id, kind, state, attempts, max_attempts, run_after, "
                  "created_at, duration_s", jobs)  # fmt: skip
            for name, value in (
                ("episodes:scored", n),
                ("stored_bytes", float(sizes.sum())),
                ("jobs:done", n),
                ("scoring:sum", float(durations.sum())),
            ):
                gained[name] = gained.get(name, 0.0) + value
            edges = np.searchsorted(np.array(BUCKETS), durations, side="left")
            for b, count in zip(*np.unique(edges, return_counts=True), strict=True):
                name = f"scoring:le:{BUCKETS[b]!r}" if b < len(BUCKETS) else "scoring:le:inf"
                gained[name] = gained.get(name, 0.0) + int(count)
        cur.execute("SET session_replication_role = DEFAULT")
        for name, value in gained.items():
            cur.execute(
                "INSERT INTO tallies (name, value) VALUES (%s, %s) ON CONFLICT (name) "
                "DO UPDATE SET value = tallies.value + excluded.value",
                (name, value),
            )
        conn.commit()
    with psycopg.connect(dsn, autocommit=True) as conn:
        conn.execute("VACUUM ANALYZE")
    return gained


def raw_eligible_ids(dsn: str) -> float:
    import psycopg

    sql = (
        "SELECT e.id, e.dataset FROM episodes e WHERE e.status = 'scored' AND NOT EXISTS "
        "(SELECT 1 FROM episode_flags f WHERE f.episode_id = e.id) ORDER BY e.dataset, e.id"
    )
    with psycopg.connect(dsn) as conn:
        t0 = time.perf_counter()
        rows = conn.execute(sql).fetchall()
        took = time.perf_counter() - t0
    assert rows
    return took


def index_loads(sa_url: str, tmp: Path) -> dict[str, float]:
    """The index's full load in process, both ways, alternating: aggregated columns (what a fresh
    server does on PostgreSQL) and rows through the driver (what it did before)."""
    from service.db.engine import reading
    from service.mixing.index import EligibilityIndex

    rt = Runtime.open(
        Settings(data_dir=tmp / "load", workers=0, bootstrap_admin_key=KEY, database_url=sa_url)
    )
    times: dict[str, list[float]] = {"bulk": [], "rows": []}
    try:
        for _ in range(2):
            for way in ("rows", "bulk"):
                with reading(rt.factory) as s:
                    t0 = time.perf_counter()
                    EligibilityIndex()._reader.read(s, None, bulk=way == "bulk")
                    times[way].append(time.perf_counter() - t0)
    finally:
        rt.close()
    return {f"load_{k}": min(v) for k, v in times.items()}


def rss_mb(pid: int, field: str = "VmRSS") -> float:
    """Resident memory now; field="VmHWM": the most the process has held so far."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(f"{field}:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def timed(fn: Any) -> tuple[float, Any]:
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def measure(dsn: str, sa_url: str, tmp: Path, n: int) -> dict[str, Any]:
    import psycopg

    out: dict[str, Any] = {"raw": min(raw_eligible_ids(dsn) for _ in range(2))}
    out.update(index_loads(sa_url, tmp))
    data = tmp / f"serve-{time.monotonic_ns()}"  # a fresh directory: no saved index
    with (
        winnow_process(data, 600, 120, workers="0", database_url=sa_url) as (url, proc),
        WinnowClient(url, KEY, timeout=1800) as c,
        httpx.Client(base_url=url, headers={"Authorization": f"Bearer {KEY}"}, timeout=1800) as h,
    ):
        out["rss_start"] = rss_mb(proc.pid)
        ask = {"T": 2.0, "n": n, "seed": 7}
        out["first"], m = timed(lambda: c.mix(**ask))
        out["rss_index"] = rss_mb(proc.pid)
        out["rss_load_peak"] = rss_mb(proc.pid, "VmHWM")  # the load's ranges in flight
        out["warm"] = min(timed(lambda: c.mix(**ask))[0] for _ in range(3))
        out["new_seed"] = min(timed(lambda i=i: c.mix(**{**ask, "seed": 100 + i}))[0]
                              for i in range(3))  # fmt: skip
        victim = next(e["episode_id"] for e in m["entries"] if e["dataset"] == "ds00")
        h.post(f"/episodes/{victim}/review", json={"verdict": "drop"}).raise_for_status()
        out["after_write"] = timed(lambda: c.mix(**ask))[0]

        def report() -> None:
            h.get("/datasets/ds00/report").raise_for_status()

        out["report"] = timed(report)[0]

        def flagged() -> None:
            r = h.get("/episodes", params={"dataset": "ds00", "flagged": "true", "limit": 100})
            r.raise_for_status()
            assert len(r.json()["items"]) == 100

        out["flagged"] = min(timed(flagged)[0] for _ in range(3))

        def scrape() -> None:
            r = h.get("/metrics")
            r.raise_for_status()
            assert "winnow_jobs" in r.text

        out["metrics"] = min(timed(scrape)[0] for _ in range(3))
        for line in h.get("/metrics").text.splitlines():
            if line.startswith("winnow_mix_index_bytes "):
                out["index_mb"] = float(line.split()[1]) / 2**20
        out["rss_end"] = rss_mb(proc.pid)
        with psycopg.connect(dsn) as conn:
            row = conn.execute(
                "SELECT count(*) FROM pg_stat_activity WHERE datname = current_database() "
                "AND pid <> pg_backend_pid()"
            ).fetchone()
            out["connections"] = int(row[0]) if row else 0
            size = conn.execute("SELECT pg_database_size(current_database())").fetchone()
            out["db_gb"] = (size[0] if size else 0) / 2**30
    shutil.rmtree(data, ignore_errors=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="1000000,10000000")
    ap.add_argument("--n", type=int, default=100_000, help="entries per /mix")
    args = ap.parse_args()
    sizes = [int(x) for x in args.sizes.split(",")]
    tmp = Path(tempfile.mkdtemp(prefix="winnow-bench-", dir=ROOT / "bench"))
    try:
        with postgres.cluster(fsync=True) as cluster:
            if cluster is None:
                raise SystemExit("this benchmark needs the PostgreSQL server binaries")
            sa_url = cluster.new_database()
            dsn = sa_url.replace("+psycopg", "")
            setup = Settings(
                data_dir=tmp / "setup", workers=0, bootstrap_admin_key=KEY, database_url=sa_url
            )
            rt = Runtime.open(setup)
            prepare(rt)
            rt.close()
            loaded, results = 0, {}
            for size in sizes:
                t0 = time.perf_counter()
                load(dsn, loaded, size)
                took = time.perf_counter() - t0
                print(f"loaded {size - loaded:,} episodes in {took:.0f} s "
                      f"({(size - loaded) / took:,.0f}/s, with their metrics, flags and jobs)",
                      flush=True)  # fmt: skip
                loaded = size
                results[size] = measure(dsn, sa_url, tmp, args.n)
                print(json.dumps({size: results[size]}), flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    buf = io.StringIO()
    cols = list(results)
    buf.write(f"{'PostgreSQL, fresh winnow serve':52}" + "".join(f"{c:>14,}" for c in cols) + "\n")
    rows = [
        ("raw-driver eligible-id read (baseline), s", "raw", 1),
        ("index load in process, rows through the driver, s", "load_rows", 1),
        ("index load in process, aggregated columns, s", "load_bulk", 1),
        ("first /mix, index built from the database, s", "first", 1),
        ("  ratio to the raw read", None, 1),
        ("warm /mix, s", "warm", 1),
        ("/mix with a new seed, s", "new_seed", 1),
        ("first /mix after a review, s", "after_write", 1),
        ("dataset report (largest dataset), s", "report", 1),
        ("flagged page (100), s", "flagged", 1),
        ("/metrics scrape, s", "metrics", 1),
        ("server RSS before the index, MB", "rss_start", 1),
        ("the index's columns (winnow_mix_index_bytes), MB", "index_mb", 1),
        ("server RSS with the index, MB", "rss_index", 1),
        ("server peak RSS while loading it (VmHWM), MB", "rss_load_peak", 1),
        ("  bytes per episode", None, 1),
        ("connections held by the server", "connections", 1),
        ("database size, GB", "db_gb", 1),
    ]
    for label, key, _ in rows:
        vals = []
        for size in cols:
            r = results[size]
            if label.strip() == "ratio to the raw read":
                vals.append(f"{r['first'] / r['raw']:.2f}x")
            elif label.strip() == "bytes per episode":
                vals.append(f"{(r['rss_index'] - r['rss_start']) * 2**20 / size:.0f}")
            else:
                assert key is not None
                value = r.get(key, float("nan"))
                vals.append(f"{value:.3f}" if isinstance(value, float) else str(value))
        buf.write(f"{label:52}" + "".join(f"{v:>14}" for v in vals) + "\n")
    print(buf.getvalue())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
