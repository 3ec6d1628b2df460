"""The dataset report over 100,000 scored episodes, and the relative-flag query beside it.

Episodes, metrics and vectors are bulk-inserted straight into a temporary SQLite database (the
shape the `core` scorer writes), then the report is built in-process and fetched over HTTP.
Baseline, side by side: the course's `dataset_report` computed from the same data held in
memory as per-episode arrays (what a script without a database would do).

    .venv/bin/python bench/report_100k.py [--episodes 100000]
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
from sqlalchemy import insert

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from service.app import create_app, prepare  # noqa: E402
from service.config import Settings  # noqa: E402
from service.datasets.report import build_report  # noqa: E402
from service.datasets.statistics import report_input  # noqa: E402
from service.db.engine import reading, transaction  # noqa: E402
from service.db.models import Episode, EpisodeMetric, EpisodeVector  # noqa: E402
from service.runtime import Runtime  # noqa: E402

KEY = "bench-admin-key-0123456789abcdef"


def populate(rt: Runtime, n: int, dims: int = 7, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    lengths = rng.integers(200, 1500, n)
    per_episode_actions = []
    batch = 5000
    for lo in range(0, n, batch):
        hi = min(n, lo + batch)
        eps, mets, vecs = [], [], []
        for i in range(lo, hi):
            eid = f"{i:032x}"
            steps = int(lengths[i])
            # 32 sample rows stand in for the episode's actions (the sample the scorer keeps).
            a = rng.normal(0, 1, (32, dims))
            per_episode_actions.append(a)
            stats = np.concatenate(
                ([steps], a.sum(0) * steps / 32, (a * a).sum(0) * steps / 32, a.min(0), a.max(0))
            )
            eps.append(
                {
                    "id": eid,
                    "sha256": f"{i:064x}",
                    "size_bytes": 1,
                    "dataset": "big",
                    "task": "t",
                    "embodiment": "e",
                    "robot_id": "r",
                    "extra": {},
                    "status": "scored",
                    "success": bool(i % 5),
                }
            )
            jerk = float(abs(rng.normal(0.01, 0.003)))
            for name, value in (("length", steps), ("jerk", jerk), ("quality", 0.9)):
                mets.append(
                    {
                        "episode_id": eid,
                        "name": name,
                        "value": float(value),
                        "scorer": "core",
                        "scorer_version": "2.p1",
                        "dataset": "big",
                    }
                )
            for name, v in (
                ("action_stats", stats),
                ("fingerprint", rng.normal(size=28)),
                ("action_sample", a.ravel()),
            ):
                vecs.append(
                    {
                        "episode_id": eid,
                        "name": name,
                        "data": np.asarray(v, "<f8").tobytes(),
                        "scorer": "core",
                        "dataset": "big",
                    }
                )
        with transaction(rt.factory) as s:
            s.execute(insert(Episode), eps)
            s.execute(insert(EpisodeMetric), mets)
            s.execute(insert(EpisodeVector), vecs)
    return per_episode_actions


def course_report(episodes: list[np.ndarray], lengths: np.ndarray) -> dict[str, float]:
    """The course's dataset_report arithmetic on in-memory arrays (printing left out)."""
    all_actions = np.concatenate(episodes)
    out = {"mean_len": float(np.mean(lengths)), "std_len": float(np.std(lengths))}
    for d in range(all_actions.shape[1]):
        col = all_actions[:, d]
        out[f"util{d}"] = (col.max() - col.min()) / (2 * max(abs(col.max()), abs(col.min())) + 1e-8)
    jerks = [float(np.mean(np.abs(np.diff(a, n=3, axis=0)))) for a in episodes]
    # The course evaluates mean and std inside the generator, once per episode: O(n²), about
    # ten minutes at 10^5 episodes. Hoisted here, so the baseline is the fast version of it.
    threshold = np.mean(jerks) + 2 * np.std(jerks)
    out["high_jerk"] = sum(1 for j in jerks if j > threshold)
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=100_000)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--keep", action="store_true", help="keep the database for inspection")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="winnow-bench-", dir=ROOT / "bench"))
    settings = Settings(data_dir=tmp, workers=0, bootstrap_admin_key=KEY)
    rt = Runtime.open(settings)
    prepare(rt)
    t0 = time.perf_counter()
    actions = populate(rt, args.episodes)
    print(f"populated {args.episodes:,} scored episodes in {time.perf_counter() - t0:.1f} s")

    import cProfile
    import pstats

    prof = cProfile.Profile() if "--profile" in sys.argv else None
    t0 = time.perf_counter()
    if prof:
        prof.enable()
    with reading(rt.factory) as s:
        rep = build_report(report_input(s, "big"))
    in_process = time.perf_counter() - t0
    if prof:
        prof.disable()
        pstats.Stats(prof).sort_stats("cumtime").print_stats(20)

    app = create_app(settings, runtime=rt)

    async def over_http() -> tuple[float, float]:
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(
                transport=transport,
                base_url="http://bench",
                headers={"Authorization": f"Bearer {KEY}"},
            ) as c:
                t = time.perf_counter()
                r = await c.get("/datasets/big/report")
                r.raise_for_status()
                report_s = time.perf_counter() - t
                t = time.perf_counter()
                r = await c.get(
                    "/episodes",
                    params={
                        "dataset": "big",
                        "reason": "length_outlier,jerk_outlier",
                        "limit": 100,
                    },
                )
                r.raise_for_status()
                return report_s, time.perf_counter() - t

    http_s, flagged_s = asyncio.run(over_http())
    lengths = np.array([1.0] * len(actions))
    t0 = time.perf_counter()
    course_report(actions, lengths)
    course_s = time.perf_counter() - t0
    sample = rep["diversity"]["sample_size"]
    print(f"episodes in report: {rep['episodes']:,}, diversity sample {sample}")
    print(f"report in-process:             {in_process * 1000:8.0f} ms")
    print(f"report over HTTP (ASGI):       {http_s * 1000:8.0f} ms   target < 1000 ms")
    print(f"flagged page (relative rules): {flagged_s * 1000:8.0f} ms")
    print(
        f"baseline: course report on in-memory arrays: {course_s * 1000:8.0f} ms "
        f"(ratio winnow/course {http_s / course_s:.2f}x)"
    )
    rt.close()
    import shutil

    if "--keep" in sys.argv:
        print(f"kept {tmp}")
    else:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
