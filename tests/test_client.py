"""The Python SDK and the `winnow-client` CLI against the real server on loopback."""

from __future__ import annotations

import asyncio
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
import typing
from pathlib import Path

import httpx
import numpy as np
import pytest
from winnow_client import (
    AsyncWinnowClient,
    Forbidden,
    NotFound,
    Unprocessable,
    WinnowClient,
    ops,
    uploader,
)
from winnow_client.models import SCHEMAS, BatchResult

from service.app import create_app, prepare
from service.config import Settings
from service.runtime import Runtime
from tests.conftest import ADMIN_KEY, DEADLINE_S, Live, running
from tests.factory import episode_bytes, smooth, upload

ROOT = Path(__file__).resolve().parents[1]
SQLITE = pytest.mark.parametrize("settings", ["sqlite"], indirect=True)


def test_client_models_match_the_server_schema(tmp_path: Path) -> None:
    schema = create_app(Settings(data_dir=tmp_path)).openapi()
    components = schema["components"]["schemas"]
    for name, model in SCHEMAS.items():
        server = set(components[name]["properties"])
        client = set(typing.get_type_hints(model))
        assert client == server, f"{name}: client {client ^ server} differs"


def test_every_client_operation_exists_on_the_server_and_back(tmp_path: Path) -> None:
    paths = create_app(Settings(data_dir=tmp_path)).openapi()["paths"]
    built: list[ops.Op[typing.Any]] = [
        ops.upload(b"x"), ops.upload_batch([("a.mcap", b"x")]), ops.episode("e"),
        ops.episodes_page(), ops.series("e"), ops.inspect("e"),
        ops.review("e", "keep"), ops.reviews("e"), ops.datasets(), ops.report("d"),
        ops.report_text("d"), ops.normalization("d"), ops.flags_summary(), ops.flag_reasons(),
        ops.worst("d"), ops.worst("d", flag=True), ops.spot_check("d"), ops.spot_check_status(1),
        ops.mix(), ops.mix_weights([1.0]), ops.store_mix(), ops.stored_mix("m"), ops.whoami(),
        ops.health(), ops.create_key("robot"), ops.revoke_key("k"), ops.download("e"),
        ops.dataset_config("d"), ops.set_dataset_config("d", {}), ops.policy("d"),
        ops.set_policy("d", {}), ops.rescore("d"), ops.compare("a", "b"), ops.spot_checks("d"),
        ops.keys(), ops.metrics(), ops.events(), ops.cancel_upload("u"), ops.known([]),
        ops.edit("e", task="t"), ops.delete("e"), ops.edits("e"), ops.bulk_edit({}, {}),
        ops.bulk_review({}, "keep"), ops.mix_changes("m"), ops.weight_sets(),
        ops.weight_set("w"), ops.weight_set_versions("w"), ops.put_weight_set("w", {}),
        ops.learn_weights("w"), ops.learn_job("w", 7), ops.start_export("m", "hdf5"),
        ops.export("x"), ops.mix_exports("m"), ops.export_archive("x"), ops.frame("e", "/c"),
        ops.mix_overlap("m", "m2"),
    ]  # fmt: skip
    templates = {
        "e": "{episode_id}", "d": "{name}", "1": "{check_id}", "m": "{mix_id}", "k": "{key_id}",
        "u": "{upload_id}", "w": "{name}", "7": "{job_id}", "x": "{export_id}",
    }  # fmt: skip
    covered = set()
    for op in built:
        template = "/".join(templates.get(p, p) for p in op.path.split("/"))
        assert template in paths and op.method.lower() in paths[template], (op.method, op.path)
        covered.add((op.method, template))
    # The resumable-upload protocol is spoken by winnow_client.uploader.
    covered |= {("POST", "/uploads"), ("HEAD", "/uploads/{upload_id}")}
    covered |= {("PATCH", "/uploads/{upload_id}")}
    server = {(m.upper(), p) for p, o in paths.items() for m in o}
    assert server - covered == set(), "server operations the client does not cover"


def test_server_sent_events_parse_as_the_server_writes_them() -> None:
    stream = [": connected", "", "id: 7", "event: scored", 'data: {"episode_id": "e"}', "",
              ": heartbeat", ""]  # fmt: skip
    assert list(ops.parse_events(iter(stream))) == [{"id": 7, "kind": "scored", "episode_id": "e"}]


@SQLITE
def test_sync_and_async_clients_share_endpoints_errors_and_results(live: Live) -> None:
    data = episode_bytes(40)
    with WinnowClient(live.url, ADMIN_KEY) as c:
        up = c.upload(data, dataset="sdk", task="pick")
        assert up["sha256"] == hashlib.sha256(data).hexdigest() and not up["duplicate"]
        assert c.upload(data, dataset="sdk")["duplicate"]  # safe to retry
        live.drain()
        assert c.wait_until_scored(up["id"])["status"] == "scored"
        assert [e["id"] for e in c.episodes(dataset="sdk", limit=1)] == [up["id"]]
        with pytest.raises(NotFound, match="no episode"):
            c.episode("nope")
        with pytest.raises(Unprocessable):
            c.upload(episode_bytes(10, metadata={"task": "no dataset"}))
    with WinnowClient(live.url, live.key("trainer")) as trainer, pytest.raises(Forbidden) as exc:
        trainer.review(up["id"], "keep")
    assert exc.value.status == 403 and "trainer key cannot review" in exc.value.message

    async def from_async() -> tuple[str, list[str]]:
        async with AsyncWinnowClient(live.url, ADMIN_KEY) as a:
            ep = await a.episode(up["id"])
            ids = [e["id"] async for e in a.episodes(dataset="sdk")]
            with pytest.raises(NotFound):
                await a.episode("nope")
            second = await a.upload(episode_bytes(41), dataset="sdk")
            return ep["status"], [*ids, second["id"]]

    status, ids = asyncio.run(from_async())
    assert status == "scored" and ids[0] == up["id"] and len(ids) == 2


@SQLITE
def test_retries_back_off_on_connection_errors_and_429(live: Live) -> None:
    attempts: list[str] = []
    hooks = {"request": [lambda r: attempts.append(str(r.url))]}
    dead = WinnowClient("http://127.0.0.1:9", ADMIN_KEY, retry=ops.Retry(attempts=3, base_s=0.01))
    dead.http.event_hooks = hooks
    with pytest.raises(httpx.ConnectError):
        dead.whoami()
    assert len(attempts) == 3
    limiter = live.app.state.limiter
    limiter.per_second, limiter.burst = 2.0, 1
    try:
        with WinnowClient(live.url, live.key("trainer"), retry=ops.Retry(attempts=6)) as c:
            codes: list[int] = []
            c.http.event_hooks = {"response": [lambda r: codes.append(r.status_code)]}
            for _ in range(3):
                c.datasets()
        assert 429 in codes and codes[-1] == 200  # limited, waited Retry-After, went through
    finally:
        limiter.per_second, limiter.burst = live.settings.rate_limit_per_second, 200


def _cli(live: Live, *args: str, key: str = ADMIN_KEY) -> subprocess.Popen[bytes]:
    env = {**os.environ, "WINNOW_URL": live.url, "WINNOW_API_KEY": key}
    return subprocess.Popen(
        [sys.executable, "-m", "winnow_client", *args],
        env=env,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )


def _run(live: Live, *args: str, key: str = ADMIN_KEY) -> str:
    proc = _cli(live, *args, key=key)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out.decode()
    return out.decode()


@SQLITE
def test_files_gone_from_the_server_are_reported_and_resent_on_request(
    live: Live, api: httpx.Client, tmp_path: Path
) -> None:
    """The record says both files went to this server; one was deleted there since (or the
    server was reset). It is not sent again unasked, nor called "already on the server"."""
    logs = tmp_path / "robot_logs"
    logs.mkdir()
    for i in range(2):
        (logs / f"ep{i}.mcap").write_bytes(episode_bytes(30 + i, seed=i))
    assert "uploaded 2, skipped 0" in _run(live, "upload", str(logs), "--dataset", "fleet",
                                           "--no-progress")  # fmt: skip
    items = api.get("/episodes", params={"dataset": "fleet"}).json()["items"]
    api.delete(f"/episodes/{items[0]['id']}", params={"note": "a test run"}).raise_for_status()
    again = _run(live, "upload", str(logs), "--dataset", "fleet", "--no-progress", "--json",
                 str(tmp_path / "summary.json"))  # fmt: skip
    assert "uploaded 0, skipped 1 (already on the server), failed 0" in again
    assert "not sent 1: uploaded to this server before" in again and "--resend" in again
    assert len(json.loads((tmp_path / "summary.json").read_text())["gone"]) == 1
    resent = _run(live, "upload", str(logs), "--dataset", "fleet", "--no-progress", "--resend")
    assert "uploaded 1, skipped 1" in resent and "not sent" not in resent
    assert len(api.get("/episodes", params={"dataset": "fleet"}).json()["items"]) == 2


@SQLITE
def test_a_folder_uploaded_to_one_server_is_sent_to_another(live: Live, tmp_path: Path) -> None:
    """The folder's record names the first server's episodes; a second server holds none of
    them, so they are sent to it, not skipped as if it did (staging, then production)."""
    logs = tmp_path / "robot_logs"
    logs.mkdir()
    for i in range(2):
        (logs / f"ep{i}.mcap").write_bytes(episode_bytes(30 + i, seed=i))
    first = _run(live, "upload", str(logs), "--dataset", "fleet", "--no-progress")
    assert "uploaded 2, skipped 0" in first
    other = Settings(data_dir=tmp_path / "other", workers=0, bootstrap_admin_key=ADMIN_KEY)
    rt = Runtime.open(other)
    try:
        prepare(rt)
        with running(create_app(other, runtime=rt)) as url:
            second = Live(url, rt, other)
            out = _run(second, "upload", str(logs), "--dataset", "fleet", "--no-progress")
            assert "uploaded 2, skipped 0" in out, out
            with second.client() as c:
                assert len(c.get("/episodes", params={"dataset": "fleet"}).json()["items"]) == 2
            assert "uploaded 0, skipped 2" in _run(
                second, "upload", str(logs), "--dataset", "fleet", "--no-progress"
            )
    finally:
        rt.close()
    # Back on the first server: it is asked, and it holds them.
    assert "uploaded 0, skipped 2" in _run(
        live, "upload", str(logs), "--dataset", "fleet", "--no-progress"
    )


@SQLITE
def test_cli_uploads_a_folder_skips_what_is_stored_and_reports(
    live: Live, api: httpx.Client, tmp_path: Path
) -> None:
    logs = tmp_path / "robot_logs"
    (logs / "day2").mkdir(parents=True)
    for i in range(3):
        (logs / f"ep{i}.mcap").write_bytes(episode_bytes(30 + i, seed=i))
    (logs / "day2" / "copy.mcap").write_bytes((logs / "ep0.mcap").read_bytes())
    (logs / "notes.txt").write_text("not an episode")
    robot = live.key("robot")  # what robots use: it may upload, not read
    out = _run(live, "upload", str(logs), "--dataset", "fleet", "--no-progress", "--json",
               str(tmp_path / "summary.json"), key=robot)  # fmt: skip
    assert "failed 0" in out
    assert len(api.get("/episodes", params={"dataset": "fleet"}).json()["items"]) == 3
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["uploaded"] + summary["skipped"] == 4 and summary["failed"] == []
    again = _run(live, "upload", str(logs), "--dataset", "fleet", "--no-progress", key=robot)
    assert "uploaded 0, skipped 4" in again
    # Stored by someone else (no record here): still skipped by sha256.
    fresh = _run(live, "upload", str(logs / "ep1.mcap"), "--dataset", "fleet", "--no-progress",
                 "--record", str(tmp_path / "other.json"), key=robot)  # fmt: skip
    assert "uploaded 0, skipped 1" in fresh
    live.drain()
    flagged = _run(live, "flagged", "--dataset", "fleet")
    assert "flagged" in flagged
    report = _run(live, "report", "fleet")
    assert "DATASET QUALITY REPORT: fleet" in report
    mix = _run(live, "mix", "-T", "1", "-n", "9", "-o", str(tmp_path / "mix.ndjson"),
               "--format", "ndjson")  # fmt: skip
    lines = (tmp_path / "mix.ndjson").read_text().splitlines()
    assert len(lines) == 10 and json.loads(lines[0])["n"] == 9 and mix == ""
    eid = api.get("/episodes", params={"dataset": "fleet"}).json()["items"][0]["id"]
    assert "drop" in _run(live, "review", eid, "drop", "--note", "blurry")
    assert api.get(f"/episodes/{eid}").json()["verdict"] == "drop"
    edited = _run(live, "edit", eid, "--task", "stack cups", "--success", "false", "--note", "log")
    assert "task='stack cups'" in edited and "success=False" in edited
    (change, *_rest) = api.get(f"/episodes/{eid}/edits").json()
    assert change["note"] == "log"
    # A file without a dataset: the server's hint comes back in the command's own words.
    (logs / "day3").mkdir()
    (logs / "day3" / "nodataset.mcap").write_bytes(episode_bytes(30, metadata={"task": "x"}))
    proc = _cli(live, "upload", str(logs / "day3"), "--no-progress", key=robot)
    failed = proc.communicate(timeout=120)[0].decode()
    assert proc.returncode == 1 and "pass --dataset ..." in failed and "?dataset=" not in failed


@SQLITE
def test_the_sdk_sends_many_files_in_one_archive(live: Live, tmp_path: Path) -> None:
    on_disk = tmp_path / "ep.mcap"
    on_disk.write_bytes(episode_bytes(33, seed=5))
    with WinnowClient(live.url, ADMIN_KEY) as c:
        result = c.upload_batch([on_disk, ("mem.mcap", episode_bytes(34, seed=6))], dataset="b")
    assert (result["stored"], result["refused"]) == (2, 0)
    assert [i["name"] for i in result["items"]] == [str(on_disk), "mem.mcap"]

    async def again() -> BatchResult:
        async with AsyncWinnowClient(live.url, ADMIN_KEY) as a:
            return await a.upload_batch([on_disk, ("bad.mcap", b"not mcap")], dataset="b")

    answer = asyncio.run(again())
    assert [i["status"] for i in answer["items"]] == [200, 400]
    assert answer["items"][0]["id"] == result["items"][0]["id"]


@SQLITE
def test_the_uploader_batches_small_files_and_sends_large_ones_over_tus(
    live: Live, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from tests import hostile

    logs = tmp_path / "logs"
    logs.mkdir()
    for i in range(4):
        (logs / f"ep{i}.mcap").write_bytes(episode_bytes(30 + i, seed=i))
    (logs / "ep0_copy.mcap").write_bytes((logs / "ep0.mcap").read_bytes())
    (logs / "corrupt.mcap").write_bytes(hostile.bad_crc())
    (logs / "large.mcap").write_bytes(episode_bytes(3000, seed=9))
    monkeypatch.setattr(uploader, "BATCH_FILE_MAX", 100_000)  # large.mcap is larger
    monkeypatch.setattr(uploader, "BATCH_FILES", 3)
    files = uploader.find_files([logs])

    def run() -> tuple[dict[str, uploader.Outcome], list[tuple[str, str]]]:
        sent: list[tuple[str, str]] = []
        with WinnowClient(live.url, live.key("robot")) as c:
            c.http.event_hooks["request"].append(lambda r: sent.append((r.method, r.url.path)))
            up = uploader.Uploader(
                c, uploader.Record(tmp_path / "rec.json"), metadata={"dataset": "imp"}
            )
            summary = up.run(files, concurrency=2)
        return {o.path.name: o for o in summary.outcomes}, sent

    outcomes, sent = run()
    assert {name: o.status for name, o in outcomes.items()} == {
        "ep0_copy.mcap": "skipped",  # the same bytes as ep0, after it in the same archive
        "corrupt.mcap": "failed",
        "ep0.mcap": "uploaded",
        "ep1.mcap": "uploaded",
        "ep2.mcap": "uploaded",
        "ep3.mcap": "uploaded",
        "large.mcap": "uploaded",
    }
    assert "invalid_mcap" in outcomes["corrupt.mcap"].reason
    assert outcomes["ep0_copy.mcap"].episode_id == outcomes["ep0.mcap"].episode_id
    # Six small files, three a request, in name order: ep0 and its copy share the first.
    assert sent.count(("POST", "/episodes/batch")) == 2
    assert sent.count(("POST", "/uploads")) == 1  # the large one, resumable
    # Again: everything stored is skipped without a byte sent; the corrupt file is tried
    # alone (one file left: tus, as a single upload goes).
    outcomes, sent = run()
    assert [o.status for o in outcomes.values()].count("skipped") == 6
    assert ("POST", "/episodes/batch") not in sent
    # A server from before batches (its answer: no such route): each file alone, over tus.
    real = ops.upload_batch

    def old_server(*args: typing.Any, **kw: typing.Any) -> ops.Op[typing.Any]:
        op = real(*args, **kw)
        op.path = "/nowhere/batch"
        return op

    monkeypatch.setattr(ops, "upload_batch", old_server)
    (tmp_path / "rec.json").unlink()
    more = [logs / "ep1.mcap", logs / "ep2.mcap"]
    for i, path in enumerate(more):
        path.write_bytes(episode_bytes(50 + i, seed=40 + i))
    files = more
    outcomes, sent = run()
    assert [o.status for o in outcomes.values()] == ["uploaded", "uploaded"]
    assert sent.count(("POST", "/nowhere/batch")) == 1 and sent.count(("POST", "/uploads")) == 2


@SQLITE
def test_cli_flagged_shows_verdicts(live: Live, api: httpx.Client) -> None:
    bad = smooth(30)
    bad[3, 0] = np.nan
    eids = [upload(api, bad, dataset="v", robot_id=f"r{i}") for i in range(2)]
    live.drain()
    api.post(f"/episodes/{eids[0]}/review", json={"verdict": "keep"}).raise_for_status()
    out = _run(live, "flagged", "--dataset", "v")
    lines = {line.split()[0]: line for line in out.splitlines() if line.startswith(eids[0][:8])}
    assert "keep" in lines[eids[0]] and "nan_or_inf" in lines[eids[0]]
    assert "2 flagged, 1 of them reviewed" in out


def test_cli_errors_name_flags_not_query_parameters() -> None:
    from winnow_client.cli import in_cli_words

    flags = frozenset({"--dataset", "--robot-id"})
    assert (
        in_cli_words("or pass ?dataset=... (see docs)", flags) == "or pass --dataset ... (see docs)"
    )
    assert in_cli_words("give ?robot_id= and ?cursor=x", flags) == "give --robot-id and ?cursor=x"


def _wait(condition: typing.Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + DEADLINE_S
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


@SQLITE
def test_cli_killed_mid_upload_resumes_with_no_duplicate(
    live: Live, api: httpx.Client, tmp_path: Path
) -> None:
    folder = tmp_path / "big"
    folder.mkdir()
    data = episode_bytes(60_000, compression="none")  # ~19 MB
    (folder / "long.mcap").write_bytes(data)
    record = folder / ".winnow-uploads.json"
    proc = _cli(live, "upload", str(folder), "--dataset", "big", "--chunk-mib", "1",
                "--no-progress")  # fmt: skip
    state: dict[str, str] = {}

    def partway() -> bool:
        if not record.exists():
            return False
        entry = json.loads(record.read_text() or "{}").get(hashlib.sha256(data).hexdigest(), {})
        if "url" not in entry:
            return False
        head = api.head(entry["url"], headers={"Tus-Resumable": "1.0.0"})
        state.update(url=entry["url"], offset=head.headers.get("Upload-Offset", "0"))
        return int(state["offset"]) >= 3 << 20

    try:
        _wait(partway, "the upload to be partway")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(DEADLINE_S)
    assert int(state["offset"]) < len(data)
    out = _run(live, "upload", str(folder), "--dataset", "big", "--chunk-mib", "1",
               "--no-progress")  # fmt: skip
    assert "uploaded 1" in out
    episodes = api.get("/episodes", params={"dataset": "big"}).json()["items"]
    assert len(episodes) == 1 and episodes[0]["sha256"] == hashlib.sha256(data).hexdigest()
    head = api.head(state["url"], headers={"Tus-Resumable": "1.0.0"})
    assert head.headers["Winnow-Episode-Id"] == episodes[0]["id"]  # the same upload, resumed


@SQLITE
def test_cli_watch_uploads_a_new_file_once_it_is_complete(
    live: Live, api: httpx.Client, tmp_path: Path
) -> None:
    folder = tmp_path / "incoming"
    folder.mkdir()
    proc = _cli(live, "upload", str(folder), "--watch", "--dataset", "watched", "--settle",
                "0.3", "--max-uploads", "1", "--stop-after", "90")  # fmt: skip
    data = episode_bytes(200)
    target = folder / "new.mcap"
    with open(target, "wb") as f:  # written in two steps, like a logger finishing a file
        f.write(data[: len(data) // 2])
        f.flush()
        _wait(lambda: target.stat().st_size > 0, "the first half on disk")
        f.write(data[len(data) // 2 :])
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out.decode()
    assert "uploaded" in out.decode()
    items = api.get("/episodes", params={"dataset": "watched"}).json()["items"]
    assert len(items) == 1 and items[0]["sha256"] == hashlib.sha256(data).hexdigest()


@SQLITE
def test_the_event_stream_through_the_client(live: Live) -> None:
    with WinnowClient(live.url, ADMIN_KEY) as c:
        up = c.upload(episode_bytes(30), dataset="ev")
        first = next(iter(c.events(since=0)))
    assert first["kind"] == "uploaded" and first["episode_id"] == up["id"]

    async def one() -> dict[str, object]:
        async with AsyncWinnowClient(live.url, ADMIN_KEY) as a:
            async for event in a.events(since=0):
                return event
        raise AssertionError("no event")

    assert asyncio.run(one())["episode_id"] == up["id"]
