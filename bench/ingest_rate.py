"""Ingest end to end vs the mcap library's own decode-only rate, per encoding.

The standard episode: 1,500 steps at 50 Hz, a 7-dim action and a 14-dim joint state, zstd
chunks. Baseline, measured side by side in this run (before and after Winnow's rows, the
mean of the two): the library's reader with its decoder factories, turning each topic's
messages into a numpy array (decode only: no upload, no storage, no scoring, no database).
Winnow: a real `winnow serve` (API + 2 workers) receives the episodes over loopback HTTP and
stores, decodes, scores and writes them to SQLite; the clock stops when the last episode reads
`scored`.

    .venv/bin/python bench/ingest_rate.py [--episodes 40] [--encodings json,ros2,protobuf,ros1]
        [--batch 20]  # a second row per encoding: tar archives of 20 files to /episodes/batch
"""

from __future__ import annotations

import argparse
import datetime as dt
import io
import json
import os
import shutil
import sys
import tarfile
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from serving import KEY, wait_drained, winnow_server  # noqa: E402

from service.mcapio.write import write_episode  # noqa: E402


def standard_episode(encoding: str, seed: int) -> bytes:
    rng = np.random.default_rng(seed)
    n = 1500
    t = np.linspace(0, 30, n)[:, None]
    actions = np.sin(t * rng.uniform(0.2, 2, 7)) + rng.normal(0, 0.01, (n, 7))
    state = np.cumsum(rng.normal(0, 0.01, (n, 14)), axis=0)
    buf = io.BytesIO()
    write_episode(
        buf,
        actions=actions,
        observations=state,
        encoding=encoding,
        compression="zstd",
        times_ns=(np.arange(n) * 20_000_000).astype(np.int64),
        metadata={
            "dataset": f"bench_{encoding}",
            "task": "pick up the block",
            "success": "true",
            "embodiment": "franka",
        },
    )
    return buf.getvalue()


def library_decode(data: bytes, encoding: str) -> dict[str, np.ndarray]:
    """The course-style way: the library's reader and decoders, one object per message."""
    from mcap.reader import make_reader

    if encoding == "json":
        reader = make_reader(io.BytesIO(data))
        rows: dict[str, list[list[float]]] = {}
        for _schema, channel, message in reader.iter_messages():
            rows.setdefault(channel.topic, []).append(json.loads(message.data)["data"])
    else:
        if encoding == "ros2":
            from mcap_ros2.decoder import DecoderFactory
        elif encoding == "ros1":
            from mcap_ros1.decoder import DecoderFactory  # type: ignore[no-redef]
        else:
            from mcap_protobuf.decoder import DecoderFactory  # type: ignore[no-redef]
        reader = make_reader(io.BytesIO(data), decoder_factories=[DecoderFactory()])
        rows = {}
        for _schema, channel, _message, decoded in reader.iter_decoded_messages():
            rows.setdefault(channel.topic, []).append(list(decoded.data))
    return {topic: np.asarray(r, dtype=np.float64) for topic, r in rows.items()}


def tar_of(files: list[bytes], first: int) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.PAX_FORMAT) as t:
        for i, data in enumerate(files):
            info = tarfile.TarInfo(f"episode_{first + i:06d}.mcap")
            info.size = len(data)
            t.addfile(info, io.BytesIO(data))
    return buf.getvalue()


def winnow_ingest(files: list[bytes], data_dir: Path, workers: int, batch: int = 0) -> float:
    """One POST /episodes per file, or (`batch` > 0) tar archives of `batch` files each to
    POST /episodes/batch, an importer's path; two client threads either way."""
    headers = {"Authorization": f"Bearer {KEY}", "Content-Type": "application/octet-stream"}
    # Archives are built before the clock starts, as files on an importer's disk would be.
    archives = [tar_of(files[i : i + batch], i) for i in range(0, len(files), batch or 1)]
    with (
        winnow_server(data_dir, workers=str(workers), poll_seconds="0.05") as url,
        httpx.Client(base_url=url, headers=headers, timeout=120) as client,
    ):
        start = time.perf_counter()
        start_wall = time.time()

        def send(data: bytes) -> list[str]:
            r = client.post("/episodes", content=data)
            r.raise_for_status()
            return [r.json()["id"]]

        def send_archive(data: bytes) -> list[str]:
            r = client.post(
                "/episodes/batch", content=data, headers={"Content-Type": "application/x-tar"}
            )
            r.raise_for_status()
            assert r.json()["stored"] == len(r.json()["items"]), r.text[:500]
            return [item["id"] for item in r.json()["items"]]

        with ThreadPoolExecutor(2) as pool:
            sent = pool.map(send_archive, archives) if batch else pool.map(send, files)
            ids = [i for part in sent for i in part]
        uploaded = time.perf_counter() - start
        wait_drained(client, 600)
        page = client.get("/episodes", params={"limit": 1000})
        # The clock stops at the last scored_at the server wrote, not when the poll noticed.
        items = page.json()["items"]
        failed = [e for e in items if e["status"] == "failed"]
        if failed:
            raise RuntimeError(f"scoring failed: {failed[0]['error']}")
        last = max(dt.datetime.fromisoformat(e["scored_at"]) for e in items)
        elapsed = min(time.perf_counter() - start, last.timestamp() - start_wall)
        if os.environ.get("BENCH_VERBOSE"):
            print(f"  uploads done after {uploaded:.2f} s, all scored after {elapsed:.2f} s")
        assert len(page.json()["items"]) == len(ids)
        failed = [e for e in page.json()["items"] if e["status"] == "failed"]
        if failed:
            raise RuntimeError(f"scoring failed: {failed[0]['error']}")
        return elapsed


def library_rate(files: list[bytes], encoding: str) -> float:
    """Seconds for the library to decode every file (the baseline)."""
    t0 = time.perf_counter()
    for data in files:
        arrays = library_decode(data, encoding)
        assert arrays["/action"].shape == (1500, 7), arrays["/action"].shape
    return time.perf_counter() - t0


ENC: list[str] = []


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--encodings", default="json,ros2,protobuf,ros1")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--batch",
        type=int,
        default=0,
        help="also ingest through POST /episodes/batch, this many files an archive",
    )
    args = ap.parse_args()
    print(
        f"standard episode: 1500 steps @ 50 Hz, 7-dim action, 14-dim state, zstd; "
        f"{args.episodes} episodes per encoding; {os.cpu_count()} CPUs\n"
    )
    print(
        f"{'encoding':10} {'library decode-only':>22} {'winnow ingest e2e':>22} {'ratio':>7} target"
    )
    for encoding in args.encodings.split(","):
        ENC[:] = [encoding]
        files = [standard_episode(encoding, seed) for seed in range(args.episodes)]
        n = len(files)
        target = "4x" if encoding == "json" else "10x"  # issue 16's targets
        rows = []
        lib_runs = [library_rate(files, encoding)]
        for batch in [0, args.batch] if args.batch else [0]:
            tmp = Path(tempfile.mkdtemp(prefix="winnow-bench-", dir=ROOT / "bench"))
            try:
                rows.append((batch, winnow_ingest(files, tmp / "data", args.workers, batch)))
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
        # The baseline again after Winnow's rows, and their mean: on a shared machine the
        # speed drifts within minutes, and one baseline before would carry that into the ratio.
        lib_runs.append(library_rate(files, encoding))
        lib = sum(lib_runs) / len(lib_runs)
        for batch, ours in rows:
            how = f"{encoding} tar/{batch}" if batch else encoding
            print(
                f"{how:10} {n / lib:9.1f} ep/s {lib / n * 1000:6.1f} ms/ep "
                f"{n / ours:9.1f} ep/s {ours / n * 1000:6.1f} ms/ep {lib / ours:6.2f}x {target}"
            )
        print(
            f"{'':10} (library before / after: "
            + " / ".join(f"{t / n * 1000:.1f}" for t in lib_runs)
            + " ms/ep)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
