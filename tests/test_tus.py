"""Resumable uploads: the tus 1.0 protocol, driven by an unmodified tus client (tuspy) and by
hand for the rules a client never breaks on purpose."""

from __future__ import annotations

import base64
import datetime as dt
import hashlib
import io
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from sqlalchemy import update

from service.db.engine import transaction
from service.db.models import ResumableUpload
from service.uploads import parts
from tests.conftest import ADMIN_KEY, DEADLINE_S, Live
from tests.factory import episode_bytes

TUS = {"Tus-Resumable": "1.0.0"}
PATCH = {**TUS, "Content-Type": "application/offset+octet-stream"}


def _meta(**kv: str) -> str:
    return ",".join(f"{k} {base64.b64encode(v.encode()).decode()}" for k, v in kv.items())


def _create(api: httpx.Client, length: int, **meta: str) -> str:
    r = api.post(
        "/uploads",
        headers={**TUS, "Upload-Length": str(length), "Upload-Metadata": _meta(**meta)},
    )
    assert r.status_code == 201, r.text
    assert r.headers["Tus-Resumable"] == "1.0.0" and "Upload-Expires" in r.headers
    return str(r.headers["Location"])


def _offset(api: httpx.Client, url: str) -> int:
    r = api.head(url, headers=TUS)
    assert r.status_code == 200 and r.headers["Cache-Control"] == "no-store"
    return int(r.headers["Upload-Offset"])


def _wait_until_settled(root: Path, upload_id: str) -> None:
    """Until no request holds the upload's lock (the interrupted PATCH has finished)."""
    deadline = time.monotonic() + DEADLINE_S
    while True:
        try:
            with parts.locked(root, upload_id):
                return
        except parts.Busy:
            assert time.monotonic() < deadline, "the interrupted PATCH never finished"
            time.sleep(0.05)


def test_an_unmodified_tus_client_uploads_and_the_episode_hashes_the_same(
    live: Live, api: httpx.Client
) -> None:
    from tusclient import client as tus_client

    data = episode_bytes(3000, compression="none", metadata={"task": "pour"})
    c = tus_client.TusClient(
        f"{live.url}/uploads", headers={"Authorization": f"Bearer {ADMIN_KEY}"}
    )
    uploader = c.uploader(
        file_stream=io.BytesIO(data),
        chunk_size=64 * 1024,
        metadata={"dataset": "tus", "robot_id": "arm-7", "filename": "ep.mcap"},
        upload_checksum=True,  # tuspy sends sha1 per chunk
    )
    uploader.upload()
    assert uploader.url is not None
    head = api.head(uploader.url, headers=TUS)
    episode_id = head.headers["Winnow-Episode-Id"]
    assert int(head.headers["Upload-Offset"]) == len(data)
    ep = api.get(f"/episodes/{episode_id}").json()
    assert ep["sha256"] == hashlib.sha256(data).hexdigest()
    assert (ep["dataset"], ep["task"], ep["robot_id"]) == ("tus", "pour", "arm-7")
    assert api.get(f"/episodes/{episode_id}/mcap").content == data
    # The same bytes sent in one shot are the same episode.
    again = api.post(
        "/episodes",
        content=data,
        params={"dataset": "tus"},
        headers={"Content-Type": "application/octet-stream"},
    )
    assert again.status_code == 200 and again.json()["id"] == episode_id
    live.drain()
    assert api.get(f"/episodes/{episode_id}").json()["status"] == "scored"
    assert not list((live.settings.data_dir / "uploads").glob("*.part"))  # bytes not kept twice


def test_an_interrupted_upload_resumes_from_what_is_durably_stored(
    live: Live, api: httpx.Client
) -> None:
    from tusclient import client as tus_client

    data = episode_bytes(4000, compression="none")
    url = _create(api, len(data), dataset="resume")

    class Cut(Exception):
        pass

    root, upload_id = live.settings.data_dir / "uploads", url.rsplit("/", 1)[1]
    part = parts.path_for(root, upload_id)

    def half() -> Iterator[bytes]:
        yield data[: len(data) // 3]
        # Once the server has written some of it, the network drops mid-request.
        deadline = time.monotonic() + DEADLINE_S
        while part.stat().st_size == 0:
            assert time.monotonic() < deadline, "the server never wrote the first piece"
            time.sleep(0.01)
        raise Cut

    with pytest.raises(Cut):
        api.patch(url, content=half(), headers={**PATCH, "Upload-Offset": "0"})
    _wait_until_settled(root, upload_id)  # the server has seen the disconnect
    stored = _offset(api, url)
    assert 0 < stored <= len(data) // 3  # what arrived is kept
    assert part.stat().st_size == stored  # and is exactly what is on disk
    # The client resumes with the same URL: it asks HEAD and sends the rest.
    c = tus_client.TusClient(
        f"{live.url}/uploads", headers={"Authorization": f"Bearer {ADMIN_KEY}"}
    )
    uploader = c.uploader(file_stream=io.BytesIO(data), url=f"{live.url}{url}", chunk_size=1 << 20)
    assert uploader.offset == stored
    uploader.upload()
    episode_id = api.head(url, headers=TUS).headers["Winnow-Episode-Id"]
    assert api.get(f"/episodes/{episode_id}/mcap").content == data


def test_head_never_reports_bytes_a_crash_left_unconfirmed(live: Live, api: httpx.Client) -> None:
    data = episode_bytes(200)
    url = _create(api, len(data), dataset="crash")
    upload_id = url.rsplit("/", 1)[1]
    assert (
        api.patch(url, content=data[:100], headers={**PATCH, "Upload-Offset": "0"}).status_code
        == 204
    )
    # A crash after writing more bytes but before recording them: the file is longer.
    with open(parts.path_for(live.settings.data_dir / "uploads", upload_id), "ab") as f:
        f.write(b"garbage that was never confirmed")
    assert _offset(api, url) == 100
    done = api.patch(url, content=data[100:], headers={**PATCH, "Upload-Offset": "100"})
    assert done.status_code == 204
    assert api.get(f"/episodes/{done.headers['Winnow-Episode-Id']}/mcap").content == data


def test_protocol_rules(live: Live, api: httpx.Client) -> None:
    data = episode_bytes(100)
    url = _create(api, len(data), dataset="rules")
    opts = api.options("/uploads")
    assert opts.status_code == 204
    assert set(opts.headers["Tus-Extension"].split(",")) == {
        "creation",
        "checksum",
        "expiration",
        "termination",
    }
    assert "sha256" in opts.headers["Tus-Checksum-Algorithm"]
    assert int(opts.headers["Tus-Max-Size"]) == live.settings.max_upload_bytes
    # Version, content type, offsets.
    assert api.head(url).status_code == 412
    assert api.patch(url, content=b"x", headers={**TUS, "Upload-Offset": "0"}).status_code == 415
    first = api.patch(url, content=data[:40], headers={**PATCH, "Upload-Offset": "0"})
    assert first.status_code == 204 and first.headers["Upload-Offset"] == "40"
    stale = api.patch(url, content=data[:40], headers={**PATCH, "Upload-Offset": "0"})
    assert stale.status_code == 409 and stale.headers["Upload-Offset"] == "40"
    # Checksums: a mismatching chunk is refused with 460 and the offset stays.
    wrong = base64.b64encode(hashlib.sha256(b"other").digest()).decode()
    bad = api.patch(
        url,
        content=data[40:70],
        headers={**PATCH, "Upload-Offset": "40", "Upload-Checksum": f"sha256 {wrong}"},
    )
    assert bad.status_code == 460 and _offset(api, url) == 40
    unknown = api.patch(
        url, content=b"x", headers={**PATCH, "Upload-Offset": "40", "Upload-Checksum": "crc32 AAAA"}
    )
    assert unknown.status_code == 400 and _offset(api, url) == 40
    right = base64.b64encode(hashlib.sha256(data[40:70]).digest()).decode()
    ok = api.patch(
        url,
        content=data[40:70],
        headers={**PATCH, "Upload-Offset": "40", "Upload-Checksum": f"sha256 {right}"},
    )
    assert ok.status_code == 204 and _offset(api, url) == 70
    too_much = api.patch(
        url, content=data[70:] + b"extra", headers={**PATCH, "Upload-Offset": "70"}
    )
    assert too_much.status_code == 413 and _offset(api, url) == 70
    # Creation rules.
    assert api.post("/uploads", headers=TUS).status_code == 400  # no Upload-Length
    big = str(live.settings.max_upload_bytes + 1)
    assert api.post("/uploads", headers={**TUS, "Upload-Length": big}).status_code == 413
    odd = {**TUS, "Upload-Length": "10", "Upload-Metadata": _meta(colour="red")}
    assert api.post("/uploads", headers=odd).status_code == 400
    broken = {**TUS, "Upload-Length": "10", "Upload-Metadata": "dataset !!!"}
    assert api.post("/uploads", headers=broken).status_code == 400
    # Someone else's upload does not exist for them.
    robot = live.client(live.key("robot"))
    assert robot.head(url, headers=TUS).status_code == 404
    assert live.client(live.key("trainer")).head(url, headers=TUS).status_code == 403
    # Termination.
    assert api.delete(url, headers=TUS).status_code == 204
    assert api.head(url, headers=TUS).status_code == 404


def test_a_finished_upload_is_checked_like_a_one_shot_one(live: Live, api: httpx.Client) -> None:
    png = b"\x89PNG\r\n\x1a\n" + bytes(64)
    url = _create(api, len(png), dataset="bad")
    r = api.patch(url, content=png, headers={**PATCH, "Upload-Offset": "0"})
    assert r.status_code == 400 and r.json()["error"]["code"] == "invalid_mcap"
    assert r.headers["Tus-Resumable"] == "1.0.0"
    assert (
        api.patch(url, content=b"", headers={**PATCH, "Upload-Offset": str(len(png))}).status_code
        == 409
    )
    assert api.get("/episodes", params={"dataset": "bad"}).json()["items"] == []
    data = episode_bytes(50)
    lie = _create(api, len(data), dataset="bad", sha256="0" * 64)
    r = api.patch(lie, content=data, headers={**PATCH, "Upload-Offset": "0"})
    assert r.status_code == 400 and r.json()["error"]["code"] == "checksum_mismatch"
    assert api.get("/episodes", params={"dataset": "bad"}).json()["items"] == []


def test_abandoned_uploads_expire_and_are_cleaned_up(live: Live, api: httpx.Client) -> None:
    url = _create(api, 1000, dataset="stale")
    upload_id = url.rsplit("/", 1)[1]
    api.patch(url, content=b"\x89MCAP0\r\n", headers={**PATCH, "Upload-Offset": "0"})
    path = parts.path_for(live.settings.data_dir / "uploads", upload_id)
    assert path.exists()
    with transaction(live.runtime.factory) as s:
        s.execute(
            update(ResumableUpload)
            .where(ResumableUpload.id == upload_id)
            .values(expires_at=dt.datetime.now(dt.UTC) - dt.timedelta(seconds=1))
        )
    assert api.head(url, headers=TUS).status_code == 410
    assert api.patch(url, content=b"x", headers={**PATCH, "Upload-Offset": "8"}).status_code == 410
    _create(api, 10, dataset="fresh")  # creating uploads sweeps the expired ones
    assert api.head(url, headers=TUS).status_code == 404
    assert not path.exists()
