"""Resumable uploads of many files: tus against `/uploads`, a record on disk, skip by sha256.

The record (JSON, written atomically after every step) maps each file's sha256 to where its
upload stands: the tus URL while unfinished, the episode id (and the server's URL) once done.
After a crash or a lost network the same command picks up there: files finished on this server
are skipped, unfinished ones resume from the offset the server reports (HEAD), and files the
server already holds (by sha256, whoever uploaded them) are skipped without sending a byte. A
file the record has done on another server is asked about like any other: the folder uploaded
to a staging server, then to production, is sent to production.
"""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import hashlib
import json
import threading
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import httpx

from winnow_client import ops
from winnow_client.client import WinnowClient
from winnow_client.errors import WinnowAPIError
from winnow_client.ops import atomic_file, looks_complete, raise_for, sha256_file
from winnow_client.rosbag2 import (
    METADATA,
    Bag,
    BagError,
    is_bag,
    read_bag,
    ready,
    split_file,
    write_episode,
)

TUS = {"Tus-Resumable": "1.0.0"}
CHUNK = 8 << 20
# Files up to this size go in tar batches (POST /episodes/batch), up to BATCH_FILES or about
# BATCH_BYTES a request; larger ones go alone over tus, which resumes where a break left off.
BATCH_FILE_MAX = 16 << 20
BATCH_FILES = 100
BATCH_BYTES = 64 << 20


class Record:
    """sha256 → {"url": tus upload URL} or {"episode_id": ..., "server": base URL}; thread-safe,
    saved atomically. Records written before entries named their server count as done nowhere
    (the server is asked)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._lock = threading.Lock()
        self.entries: dict[str, dict[str, str]] = {}
        if path.exists():
            self.entries = json.loads(path.read_text() or "{}")

    def get(self, sha: str) -> dict[str, str]:
        with self._lock:
            return dict(self.entries.get(sha, {}))

    def set(self, sha: str, **values: str) -> None:
        self.set_many({sha: values})

    def set_many(self, entries: dict[str, dict[str, str]]) -> None:
        """Several entries, in one write of the record."""
        with self._lock:
            self.entries.update(entries)
            with atomic_file(self.path, ".winnow-record-") as f:
                f.write(json.dumps(self.entries, indent=1, sort_keys=True).encode())


@dataclass
class Outcome:
    path: Path
    status: str  # uploaded | skipped | gone (uploaded before, no longer on the server) | failed
    episode_id: str | None = None
    reason: str = ""
    note: str = ""  # something to act on, whatever the status


@dataclass
class Summary:
    outcomes: list[Outcome] = field(default_factory=list)

    def count(self, status: str) -> int:
        return sum(1 for o in self.outcomes if o.status == status)

    def lines(self) -> list[str]:
        out = [
            f"uploaded {self.count('uploaded')}, skipped {self.count('skipped')} "
            f"(already on the server), failed {self.count('failed')}"
        ]
        if gone := self.count("gone"):
            out.append(
                f"not sent {gone}: uploaded to this server before, which no longer holds "
                f"{'them' if gone > 1 else 'it'} (deleted there, or the server was reset); "
                "--resend sends them again"
            )
        out += [f"  failed: {o.path}: {o.reason}" for o in self.outcomes if o.status == "failed"]
        return out


def _groups(paths: list[Path], size_of: Callable[[Path], int]) -> list[list[Path]]:
    """Consecutive runs of at most BATCH_FILES files and about BATCH_BYTES."""
    groups: list[list[Path]] = [[]]
    size = 0
    for path in paths:
        n = size_of(path)
        if groups[-1] and (len(groups[-1]) >= BATCH_FILES or size + n > BATCH_BYTES):
            groups.append([])
            size = 0
        groups[-1].append(path)
        size += n
    return [g for g in groups if g]


def find_files(paths: Iterable[Path]) -> list[Path]:
    """Files as given; under each folder given, every rosbag2 bag folder (one item, the
    folder: one recording) and every other *.mcap, in a stable order."""
    found: list[Path] = []
    for p in paths:
        if not p.is_dir() or is_bag(p):
            found.append(p)
        else:
            bags = {m.parent for m in p.rglob(METADATA) if is_bag(m.parent)}
            files = [
                q
                for q in p.rglob("*.mcap")
                if q.is_file() and not any(parent in bags for parent in q.parents)
            ]
            found += sorted([*bags, *files])
    return found


def _bag_key(bag: Bag) -> str:
    return f"bag:{bag.key()}"


def _metadata(values: dict[str, str]) -> str:
    return ",".join(f"{k} {base64.b64encode(v.encode()).decode()}" for k, v in values.items() if v)


class Uploader:
    def __init__(
        self,
        client: WinnowClient,
        record: Record,
        *,
        metadata: dict[str, str] | None = None,
        chunk_size: int = CHUNK,
        on_bytes: Callable[[int], None] = lambda n: None,
        on_file: Callable[[Outcome], None] = lambda o: None,
        resend: bool = False,
        cache: Path | None = None,
    ) -> None:
        self.client = client
        # Send files the record says this server had and it no longer holds.
        self.resend = resend
        self.record = record
        self.metadata = {k: v for k, v in (metadata or {}).items() if v}
        self.chunk_size = chunk_size
        self.on_bytes = on_bytes
        self.on_file = on_file
        self.server = str(client.http.base_url).rstrip("/")
        self.cache = cache or record.path.parent / ".winnow-bags"
        self._bags: dict[Path, Bag] = {}
        self._sources: dict[Path, Path] = {}
        self._hashes: dict[Path, str] = {}
        self._members: dict[Path, list[str]] = {}  # a bag written this run: its files' sha256

    def _done(self, sha: str) -> str | None:
        """The episode id the record has for `sha` on this server."""
        entry = self.record.get(sha)
        return entry.get("episode_id") if entry.get("server") == self.server else None

    def _finished(self, sha: str, episode_id: str) -> None:
        self.record.set(sha, episode_id=episode_id, server=self.server)

    def already_stored(self, shas: list[str]) -> dict[str, str]:
        """sha256 → episode id for the hashes the server already holds."""
        found: dict[str, str] = {}
        for i in range(0, len(shas), 1000):
            found.update(self.client.known(shas[i : i + 1000]))
        return found

    def run(self, files: list[Path], concurrency: int = 4) -> Summary:
        """Upload `files`: small ones together in tar batches (one request and one commit for
        many), large ones alone over tus (resumable); what the server holds is skipped."""
        outcomes: dict[Path, Outcome] = {}
        hashes: dict[Path, str] = {}
        for p in dict.fromkeys(files):
            try:
                hashes[p] = self._hash(p)
            except (BagError, OSError) as exc:  # this bag or file alone
                outcomes[p] = Outcome(p, "failed", reason=str(exc)[:300])
                self.on_file(outcomes[p])
        self._hashes = hashes
        # The server is asked about every file, recorded or not (one request per 1,000): a
        # record cannot know that an episode was deleted there since, or the server reset.
        shas = list(
            dict.fromkeys([*hashes.values(), *(h for m in self._members.values() for h in m)])
        )
        stored = self.already_stored(shas) if shas else {}
        pieces = {
            p: [stored[h] for h in members if h in stored] for p, members in self._members.items()
        }
        send: list[Path] = []
        for path in hashes:
            sha = hashes[path]
            done, recorded = stored.get(sha), self._done(sha)
            if not done and (self.resend or not recorded):
                send.append(path)
                continue
            self.on_bytes(self._size(path))
            if done is None:
                # Not sent again unasked: a curator may have deleted it on purpose.
                reason = (
                    f"uploaded to this server before (episode {recorded}), which no longer "
                    "holds it: deleted there, or the server was reset; --resend sends it again"
                )
                outcomes[path] = Outcome(path, "gone", reason=reason)
            else:
                if recorded != done:
                    self._finished(sha, done)
                outcomes[path] = Outcome(path, "skipped", done)
            self.on_file(outcomes[path])
        small = [p for p in send if self._size(p) <= BATCH_FILE_MAX]
        groups = _groups(small, self._size) if len(small) > 1 else []
        grouped = {p for group in groups for p in group}
        tasks = [partial(self._send_batch, group) for group in groups]
        tasks += [partial(self._send_one, p, hashes[p]) for p in send if p not in grouped]
        with ThreadPoolExecutor(max(1, concurrency)) as pool:
            for done_now in pool.map(lambda task: task(), tasks):
                for outcome in done_now:
                    outcomes[outcome.path] = outcome
                    self.on_file(outcome)
        for path, outcome in outcomes.items():
            if outcome.status in ("uploaded", "skipped"):
                self._drop_written(path)
            if pieces.get(path):
                outcomes[path] = dataclasses.replace(outcome, note=_pieces_note(pieces[path]))
        self._members.clear()
        with contextlib.suppress(OSError):
            self.cache.rmdir()  # when nothing is left in it
        return Summary([outcomes[p] for p in dict.fromkeys(files)])

    # A bag folder (rosbag2) is sent as one file: as recorded when it is one plain file,
    # else written as one MCAP under `cache`. The record keeps which sha256 a bag's contents
    # gave, so a later run skips a bag the server holds without writing it again.

    def _hash(self, path: Path) -> str:
        if not path.is_dir():
            return sha256_file(path)
        bag = self._bags[path] = read_bag(path)
        if (plain := bag.as_recorded) is not None:
            self._sources[path] = plain
            return sha256_file(plain)
        sha = self.record.get(_bag_key(bag)).get("sha256")
        return sha or self._write_bag(path)

    def _write_bag(self, path: Path) -> str:
        """Write the bag's episode file; its sha256 (also kept in the record)."""
        bag = self._bags[path]
        out = self.cache / bag.key()[:16] / f"{path.name}.mcap"
        if not out.is_file():
            write_episode(bag, out)
        self._sources[path] = out
        sha = sha256_file(out)
        self.record.set(_bag_key(bag), sha256=sha)
        # A client from before bags were one episode sent each file alone: the server may
        # hold the pieces too, which the summary then names.
        self._members[path] = [sha256_file(f) for f in bag.files if f.suffix == ".mcap"]
        return sha

    def _source(self, path: Path) -> tuple[Path, str]:
        """The file to send for `path` and its sha256 (a bag skipped by its record before is
        written now; its bytes may hash otherwise than they did)."""
        if path not in self._bags:
            return path, self._hashes[path]
        if path in self._sources:
            return self._sources[path], self._hashes[path]
        self._hashes[path] = self._write_bag(path)
        return self._sources[path], self._hashes[path]

    def _size(self, path: Path) -> int:
        if path in self._sources:
            return self._sources[path].stat().st_size
        return self._bags[path].size if path in self._bags else path.stat().st_size

    def _drop_written(self, path: Path) -> None:
        """A bag's written file once the server holds it (the record remembers its hash)."""
        written = self._sources.pop(path, None)
        if written is not None and self.cache in written.parents:
            written.unlink(missing_ok=True)
            with contextlib.suppress(OSError):
                written.parent.rmdir()

    def _send_one(self, path: Path, sha: str) -> list[Outcome]:
        try:
            source, sha = self._source(path)
            return [Outcome(path, "uploaded", self.upload(source, sha))]
        except (WinnowAPIError, httpx.HTTPError, OSError, BagError) as exc:
            return [Outcome(path, "failed", reason=str(exc)[:300])]

    def _send_batch(self, group: list[Path]) -> list[Outcome]:
        """One tar archive of `group` to POST /episodes/batch; each file's own answer."""
        try:
            sources = [self._source(p) for p in group]
            hashes = {p: sha for p, (_, sha) in zip(group, sources, strict=True)}
            result = self.client.call(ops.upload_batch([f for f, _ in sources], **self.metadata))
        except BagError as exc:
            return [Outcome(p, "failed", reason=str(exc)[:300]) for p in group]
        except WinnowAPIError as exc:
            if exc.status in (404, 405):  # a server from before batches: one at a time
                return [o for p in group for o in self._send_one(p, hashes[p])]
            return [Outcome(p, "failed", reason=str(exc)[:300]) for p in group]
        except (httpx.HTTPError, OSError) as exc:
            return [Outcome(p, "failed", reason=str(exc)[:300]) for p in group]
        items = result["items"]
        if len(items) != len(group):
            reason = f"the server answered {len(items)} items for {len(group)} files"
            return [Outcome(p, "failed", reason=reason) for p in group]
        out, done = [], {}
        for path, item in zip(group, items, strict=True):
            episode_id = item.get("id")
            if item["status"] == 202 and item.get("sha256") != hashes[path]:
                # Changed on the way (an archive has no checksum of its own per file): not
                # recorded, so the next run sends it again.
                reason = f"the server stored other bytes (sha256 {item.get('sha256')})"
                out.append(Outcome(path, "failed", reason=reason))
            elif item["status"] in (200, 202) and episode_id:
                done[hashes[path]] = {"episode_id": episode_id, "server": self.server}
                status = "uploaded" if item["status"] == 202 else "skipped"
                out.append(Outcome(path, status, episode_id))
            else:
                error = item.get("error") or {}
                reason = f"{item['status']} {error.get('code', '')}: {error.get('message', '')}"
                out.append(Outcome(path, "failed", reason=reason[:300]))
            self.on_bytes(self._size(path))
        self.record.set_many(done)
        return out

    def upload(self, path: Path, sha: str) -> str:
        """Send one file over tus, resuming a recorded upload; returns the episode id."""
        size = path.stat().st_size
        http = self.client.http
        url = self.record.get(sha).get("url")
        offset = 0
        if url:
            head = http.head(url, headers=TUS)
            if head.status_code == 200 and "Winnow-Refused" not in head.headers:
                offset = int(head.headers["Upload-Offset"])
                if "Winnow-Episode-Id" in head.headers:
                    eid = head.headers["Winnow-Episode-Id"]
                    self._finished(sha, eid)
                    return eid
            else:
                # Expired, gone, or refused when it completed (its bytes are gone; this run
                # may send it with other labels or options): start again.
                url = None
        if not url:
            r = http.post(
                "/uploads",
                headers={
                    **TUS,
                    "Upload-Length": str(size),
                    "Upload-Metadata": _metadata({**self.metadata, "sha256": sha}),
                },
            )
            raise_for(r)
            url = r.headers["Location"]
            self.record.set(sha, url=url)
        self.on_bytes(offset)
        with open(path, "rb") as f:
            f.seek(offset)
            while True:
                piece = f.read(self.chunk_size) if offset < size else b""
                digest = base64.b64encode(hashlib.sha256(piece).digest()).decode()
                r = self._patch(url, offset, piece, digest)
                if r.status_code == 409 and "Upload-Offset" in r.headers:
                    # The server holds another offset (it says which): resume from there. Any
                    # other conflict (the upload was refused) is an error, not a retry.
                    offset = int(r.headers["Upload-Offset"])
                    f.seek(offset)
                    continue
                raise_for(r)
                offset = int(r.headers["Upload-Offset"])
                self.on_bytes(len(piece))
                if "Winnow-Episode-Id" in r.headers:
                    eid = r.headers["Winnow-Episode-Id"]
                    self._finished(sha, eid)
                    return eid
                if offset >= size:
                    raise WinnowAPIError(500, "incomplete", "the server did not ingest the file")

    def _patch(self, url: str, offset: int, piece: bytes, digest: str) -> httpx.Response:
        """One chunk, retried with backoff on connection errors and 5xx/429."""
        retry = self.client.retry
        attempt = 0
        while True:
            try:
                r = self.client.http.patch(
                    url,
                    content=piece,
                    headers={
                        **TUS,
                        "Content-Type": "application/offset+octet-stream",
                        "Upload-Offset": str(offset),
                        "Upload-Checksum": f"sha256 {digest}",
                    },
                )
            except httpx.TransportError:
                if attempt + 1 >= retry.attempts:
                    raise
                time.sleep(retry.delay(attempt, None))
            else:
                if r.status_code not in (429, 500, 502, 503, 504) or attempt + 1 >= retry.attempts:
                    return r
                time.sleep(retry.delay(attempt, r))
            attempt += 1


def watch(
    folder: Path,
    uploader: Uploader,
    *,
    settle_s: float = 2.0,
    poll_s: float = 1.0,
    max_uploads: int | None = None,
    stop_after_s: float | None = None,
    report: Callable[[Outcome], None] = lambda o: None,
) -> Summary:
    """Upload each new *.mcap under `folder` once it is complete: ends with the MCAP magic and
    has not changed for `settle_s`. A rosbag2 bag folder goes as one episode once its
    recording has stopped (its metadata.yaml is written and lists complete files); a file
    named like a bag's split file waits for that. Runs until stopped, `max_uploads` or
    `stop_after_s`."""
    summary = Summary()
    seen: dict[Path, tuple[tuple[int, float], ...]] = {}
    since: dict[Path, float] = {}
    handled: set[Path] = set()
    deadline = None if stop_after_s is None else time.monotonic() + stop_after_s
    while deadline is None or time.monotonic() < deadline:
        now = time.monotonic()
        for path in find_files([folder]):
            if path in handled or (not path.is_dir() and split_file(path)):
                continue
            try:
                parts = sorted(path.iterdir()) if path.is_dir() else [path]
                sig = tuple((st.st_size, st.st_mtime) for st in (q.stat() for q in parts))
            except OSError:
                continue
            if seen.get(path) != sig:
                seen[path], since[path] = sig, now
                continue
            complete = ready(path) if path.is_dir() else looks_complete(path)
            if now - since[path] < settle_s or not complete:
                continue
            handled.add(path)
            outcome = uploader.run([path], concurrency=1).outcomes[0]
            summary.outcomes.append(outcome)
            report(outcome)
            if max_uploads is not None and len(summary.outcomes) >= max_uploads:
                return summary
        time.sleep(poll_s)
    return summary


def describe(o: Outcome) -> str:
    tail = f" -> {o.episode_id}" if o.episode_id else f": {o.reason}"
    note = f"\n         note: {o.note}" if o.note else ""
    return f"{o.status:8} {o.path}{tail}{note}"


def _pieces_note(episodes: list[str]) -> str:
    n = len(episodes)
    return (
        f"the server also holds {n} of this bag's files as episode{'s' if n > 1 else ''} of "
        f"their own ({', '.join(episodes)}), uploaded one by one by an older client: the "
        f"bag is in twice; delete {'them' if n > 1 else 'it'} (DELETE /episodes/ID, admin)"
    )


def as_json(summary: Summary) -> dict[str, Any]:
    return {
        "uploaded": summary.count("uploaded"),
        "skipped": summary.count("skipped"),
        "gone": [str(o.path) for o in summary.outcomes if o.status == "gone"],
        "failed": [
            {"path": str(o.path), "reason": o.reason}
            for o in summary.outcomes
            if o.status == "failed"
        ],
        "notes": [{"path": str(o.path), "note": o.note} for o in summary.outcomes if o.note],
    }
