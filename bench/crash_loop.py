"""SIGKILL `winnow serve` (API and workers together) again and again while robots upload and
workers score, then check that nothing acknowledged was lost and nothing half-done was kept.

Each cycle starts `winnow serve --workers 1` on the same data directory (SQLite + local
files), uploads episodes, and kills the whole process group: on odd cycles in the middle of an
upload body, on even cycles right after an acknowledgement, while the worker is scoring. At
the end one clean start drains the queue and the checks run:

- every acknowledged episode is present, scored, and its stored bytes hash to its sha256;
- every episode was scored exactly once (one `scored` event), however often its job restarted;
- no unacknowledged upload left a staged file; an episode committed just before a kill (its
  answer never arrived) is whole and scored, like any other;
- every job is done.

    .venv/bin/python bench/crash_loop.py [--cycles 100] [--batch]
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import os
import random
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from ingest_rate import tar_of  # noqa: E402
from serving import KEY, free_port, server_env, wait_drained, wait_healthy  # noqa: E402

from tests.factory import episode_bytes  # noqa: E402

HEADERS = {"Authorization": f"Bearer {KEY}", "Content-Type": "application/octet-stream"}
TAR = {**HEADERS, "Content-Type": "application/x-tar"}


def start(data: Path, port: int) -> subprocess.Popen[bytes]:
    env = server_env(
        data,
        workers="1",
        lease_seconds="2",
        poll_seconds="0.05",
        log_level="error",
        rate_limit_per_second="0",
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "service", "serve", "--port", str(port)],
        env=env,
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # its own process group: one kill takes API and workers
    )
    wait_healthy(f"http://127.0.0.1:{port}", proc)
    return proc


def kill(proc: subprocess.Popen[bytes]) -> None:
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(30)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cycles", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep", action="store_true", help="keep the data directory for a look")
    ap.add_argument(
        "--batch",
        action="store_true",
        help="upload through POST /episodes/batch (tar archives; the mid-upload kill cuts an "
        "archive inside its second file)",
    )
    args = ap.parse_args()
    scratch = Path(tempfile.mkdtemp(prefix="winnow-bench-", dir=ROOT / "bench"))
    try:
        return run(args, scratch)
    finally:
        if args.keep:
            print(f"data kept in {scratch}")
        else:
            shutil.rmtree(scratch, ignore_errors=True)


def run(args: argparse.Namespace, scratch: Path) -> int:
    rng = random.Random(args.seed)
    data = scratch / "data"
    acked: dict[str, str] = {}  # episode id -> sha256
    attempted: set[str] = set()
    seq = 0
    mid_upload = after_ack = 0
    t0 = time.perf_counter()
    for cycle in range(args.cycles):
        port = free_port()
        proc = start(data, port)
        url = f"http://127.0.0.1:{port}"
        with httpx.Client(base_url=url, headers=HEADERS, timeout=30) as c:
            files = []
            for _ in range(rng.randint(1, 3)):
                seq += 1
                files.append(episode_bytes(rng.randint(200, 3000), seed=seq))
                attempted.add(hashlib.sha256(files[-1]).hexdigest())
            if args.batch:  # the files as one archive to POST /episodes/batch
                r = c.post(
                    "/episodes/batch",
                    content=tar_of(files, seq),
                    headers=TAR,
                    params={"dataset": f"crash{seq % 3}"},
                )
                r.raise_for_status()
                answers = r.json()["items"]
                assert all(a["status"] == 202 for a in answers), answers
            else:
                answers = []
                for body in files:
                    r = c.post("/episodes", content=body, params={"dataset": f"crash{seq % 3}"})
                    r.raise_for_status()
                    answers.append(r.json())
            acked.update((a["id"], a["sha256"]) for a in answers)
            if cycle % 2 == 1:
                seq += 1
                body = episode_bytes(40_000, compression="none", seed=seq)
                attempted.add(hashlib.sha256(body).hexdigest())
                path, headers = "/episodes", HEADERS
                if args.batch:  # an archive cut inside its second file
                    seq += 1
                    small = episode_bytes(500, seed=seq)
                    attempted.add(hashlib.sha256(small).hexdigest())
                    body, path, headers = tar_of([small, body], seq), "/episodes/batch", TAR

                def pieces(
                    b: bytes = body, victim: subprocess.Popen[bytes] = proc
                ) -> Iterator[bytes]:
                    half = len(b) // 2
                    yield b[:half]
                    kill(victim)  # mid-body: the server has part of the upload
                    yield b[half:]

                with contextlib.suppress(httpx.HTTPError):
                    c.post(path, content=pieces(), headers=headers, params={"dataset": "crash"})
                mid_upload += 1
            else:
                kill(proc)  # right after the acks: the worker is likely scoring
                after_ack += 1
        if proc.poll() is None:
            kill(proc)
    elapsed = time.perf_counter() - t0

    port = free_port()
    proc = start(data, port)
    problems: list[str] = []
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=HEADERS, timeout=60) as c:
            try:
                wait_drained(c, 600)
            except RuntimeError:
                problems.append("the queue did not drain")
            stored: dict[str, dict[str, object]] = {}
            cursor = None
            while True:
                page = c.get("/episodes", params={"limit": 1000, "cursor": cursor}).json()
                stored.update({e["id"]: e for e in page["items"]})
                cursor = page["next_cursor"]
                if not cursor:
                    break
            for eid, sha in acked.items():
                ep = stored.get(eid)
                if ep is None:
                    problems.append(f"acknowledged episode {eid} is missing")
                    continue
                if ep["status"] != "scored":
                    problems.append(f"{eid}: {ep['status']} {ep.get('error')}")
                body = c.get(f"/episodes/{eid}/mcap").content
                if hashlib.sha256(body).hexdigest() != sha:
                    problems.append(f"{eid}: stored bytes do not hash to its sha256")
            unacked_present = [
                e for e in stored.values() if e["id"] not in acked and e["sha256"] in attempted
            ]
            for ep in unacked_present:
                body = c.get(f"/episodes/{ep['id']}/mcap").content
                if hashlib.sha256(body).hexdigest() != ep["sha256"] or ep["status"] != "scored":
                    problems.append(f"unacknowledged {ep['id']} is not whole and scored")
    finally:
        kill(proc)
    db = sqlite3.connect(data / "winnow.db")
    scored = dict(
        db.execute("SELECT episode_id, count(*) FROM events WHERE kind='scored' GROUP BY 1")
    )
    twice = {e: n for e, n in scored.items() if n != 1}
    if twice:
        problems.append(f"scored more than once: {twice}")
    if set(scored) != set(stored):
        problems.append("some stored episodes were never scored")
    jobs = dict(db.execute("SELECT state, count(*) FROM jobs GROUP BY 1"))
    retried = db.execute("SELECT count(*) FROM jobs WHERE attempts > 1").fetchone()[0]
    if set(jobs) != {"done"}:
        problems.append(f"jobs not all done: {jobs}")
    staged = list((data / "blobs" / ".staging").glob("*"))
    if staged:
        problems.append(f"{len(staged)} staged files left behind")
    blobs = {p.name for p in (data / "blobs").glob("??/??/*")}
    orphans = blobs - {str(e["sha256"]) for e in stored.values()}

    print(
        f"{args.cycles} kill/restart cycles in {elapsed:.0f} s "
        f"({mid_upload} mid-upload, {after_ack} right after an acknowledgement)"
    )
    print(
        f"acknowledged episodes: {len(acked)}; all present, whole and scored: "
        f"{'yes' if not problems else 'NO'}"
    )
    print(
        f"unacknowledged uploads that committed before the kill: {len(unacked_present)} "
        "(whole and scored)"
    )
    print(
        f"episodes scored exactly once: {sum(1 for n in scored.values() if n == 1)} of "
        f"{len(stored)}; jobs restarted after a kill: {retried}"
    )
    print(f"staged files left: {len(staged)}; blobs without an episode: {len(orphans)}")
    print("violations:", len(problems))
    for p in problems[:20]:
        print("  ", p)
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
