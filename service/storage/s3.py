"""Blobs in an S3-compatible bucket: `s3://bucket/prefix` → `<prefix>/ab/cd/<sha256>`.

The endpoint, region and credentials come from the usual AWS variables (`AWS_ENDPOINT_URL`,
`AWS_REGION`, `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`, profiles, instance roles: boto3's
own chain). With a custom endpoint, path-style addressing is used, which every S3-compatible
store (SeaweedFS, MinIO, Ceph) accepts.

An upload streams into a multipart upload under `<prefix>/.staging/<random>` in parts of
PART_BYTES, so memory stays bounded whatever the file's size. S3 shows no object until a
multipart upload completes, so an interrupted upload is never visible, and an abandoned one is
aborted by `sweep_stale`. Once the sha256 is known, `commit` completes the upload and copies
it server-side to its content-addressed key, then deletes the staging object. A file smaller
than one part is sent with a single PUT straight to its final key.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import os
import tempfile
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from service.storage.blobs import EachDurable, is_sha256

PART_BYTES = 8 << 20  # S3's minimum part is 5 MiB (except the last)
READ_PIECE = 1 << 20


def _client() -> Any:
    import boto3
    from botocore.config import Config

    endpoint = os.environ.get("AWS_ENDPOINT_URL_S3") or os.environ.get("AWS_ENDPOINT_URL")
    config = Config(
        s3={"addressing_style": "path" if endpoint else "auto"},
        retries={"max_attempts": 5, "mode": "standard"},
        max_pool_connections=32,
    )
    region = os.environ.get("AWS_REGION") or os.environ.get("AWS_DEFAULT_REGION") or "us-east-1"
    return boto3.session.Session().client(
        "s3", endpoint_url=endpoint or None, region_name=region, config=config
    )


def _missing(exc: Exception) -> bool:
    from botocore.exceptions import ClientError

    if not isinstance(exc, ClientError):
        return False
    code = str(exc.response.get("Error", {}).get("Code", ""))
    return code in ("404", "NoSuchKey", "NotFound")


class S3StagedBlob:
    def __init__(self, store: S3BlobStore) -> None:
        self._store = store
        self._key = f"{store.staging_prefix}{uuid.uuid4().hex}"
        self._buffer = bytearray()
        self._upload_id: str | None = None
        self._parts: list[dict[str, Any]] = []
        self._done = False
        self._sealed = False  # published: no more writes
        self._completed = False  # the multipart upload is a whole staged object now

    def write(self, data: bytes | memoryview) -> None:
        assert not self._done and not self._sealed, "write after publish/commit/abort"
        self._buffer += data
        while len(self._buffer) >= PART_BYTES:
            self._send_part(bytes(self._buffer[:PART_BYTES]))
            del self._buffer[:PART_BYTES]

    def _send_part(self, body: bytes) -> None:
        s = self._store
        if self._upload_id is None:
            started = s.client.create_multipart_upload(Bucket=s.bucket, Key=self._key)
            self._upload_id = started["UploadId"]
        number = len(self._parts) + 1
        sent = s.client.upload_part(
            Bucket=s.bucket, Key=self._key, UploadId=self._upload_id, PartNumber=number, Body=body
        )
        self._parts.append({"ETag": sent["ETag"], "PartNumber": number})

    def publish(self, sha256: str) -> None:
        assert not self._done, "publish after commit/abort"
        self._sealed = True
        s = self._store
        final = s.key_for(sha256)
        if self._upload_id is None and not self._completed:
            # One PUT, no HEAD first: the key names the bytes, so writing a copy that is
            # already there changes nothing. The buffer stays for a second publish.
            s.client.put_object(Bucket=s.bucket, Key=final, Body=bytes(self._buffer))
            return
        if not self._completed:
            if s.exists(sha256):
                return  # a large file already stored: completing it waits for a second call
            if self._buffer:
                self._send_part(bytes(self._buffer))
                self._buffer.clear()
            s.client.complete_multipart_upload(
                Bucket=s.bucket,
                Key=self._key,
                UploadId=self._upload_id,
                MultipartUpload={"Parts": self._parts},
            )
            self._upload_id = None
            self._completed = True  # the staged object is whole: `abort` deletes it
        # A server-side copy is atomic for readers: the final key appears whole or not at all.
        # The managed copy switches to multipart copy above 5 GiB.
        s.client.copy({"Bucket": s.bucket, "Key": self._key}, s.bucket, final)

    def commit(self, sha256: str) -> None:
        assert not self._done, "commit after commit/abort"
        s = self._store
        if self._upload_id is not None and s.exists(sha256):
            self.abort()  # a large file already stored: skip completing and copying it
            return
        self.publish(sha256)
        if self._completed:
            s.client.delete_object(Bucket=s.bucket, Key=self._key)
            self._completed = False
        self._buffer.clear()
        self._done = True

    def abort(self) -> None:
        if self._done:
            return
        self._done = True
        self._buffer.clear()
        s = self._store
        if self._completed:  # published from a whole staged object: drop that, not the blob
            with contextlib.suppress(Exception):  # else sweep_stale removes it later
                s.client.delete_object(Bucket=s.bucket, Key=self._key)
            self._completed = False
        if self._upload_id is not None:
            # If this fails too, sweep_stale aborts whatever is left.
            with contextlib.suppress(Exception):
                s.client.abort_multipart_upload(
                    Bucket=s.bucket, Key=self._key, UploadId=self._upload_id
                )
            self._upload_id = None


class S3BlobStore:
    def __init__(self, bucket: str, prefix: str, tmp_dir: Path, client: Any = None) -> None:
        self.bucket = bucket
        self.prefix = prefix.strip("/") + "/" if prefix.strip("/") else ""
        self.staging_prefix = f"{self.prefix}.staging/"
        self.tmp_dir = tmp_dir
        self.client = client if client is not None else _client()

    def key_for(self, sha256: str) -> str:
        if not is_sha256(sha256):
            raise ValueError(f"not a sha256 hex digest: {sha256!r}")
        return f"{self.prefix}{sha256[:2]}/{sha256[2:4]}/{sha256}"

    def barrier(self) -> EachDurable:
        return EachDurable()  # a completed PUT is durable; nothing to flush

    def stage(self) -> S3StagedBlob:
        return S3StagedBlob(self)

    def _head(self, sha256: str) -> dict[str, Any] | None:
        try:
            head: dict[str, Any] = self.client.head_object(
                Bucket=self.bucket, Key=self.key_for(sha256)
            )
            return head
        except Exception as exc:
            if _missing(exc):
                return None
            raise

    def exists(self, sha256: str) -> bool:
        return self._head(sha256) is not None

    def size(self, sha256: str) -> int:
        head = self._head(sha256)
        if head is None:
            raise FileNotFoundError(sha256)
        return int(head["ContentLength"])

    def read_range(self, sha256: str, start: int, end: int) -> Iterator[bytes]:
        if end <= start:
            return
        got = self.client.get_object(
            Bucket=self.bucket, Key=self.key_for(sha256), Range=f"bytes={start}-{end - 1}"
        )
        body = got["Body"]
        try:
            yield from body.iter_chunks(READ_PIECE)
        finally:
            body.close()

    @contextmanager
    def local_file(self, sha256: str) -> Iterator[Path]:
        self.tmp_dir.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix="blob-", suffix=".mcap", dir=self.tmp_dir)
        os.close(fd)
        path = Path(name)
        try:
            # One streamed GET: the managed download_file first HEADs the object and runs a
            # thread pool per call, which cost a worker ~6 ms of CPU per standard episode.
            got = self.client.get_object(Bucket=self.bucket, Key=self.key_for(sha256))
            body = got["Body"]
            try:
                with path.open("wb") as f:
                    for piece in body.iter_chunks(READ_PIECE):
                        f.write(piece)
            finally:
                body.close()
            yield path
        finally:
            path.unlink(missing_ok=True)

    def presign(self, sha256: str, expires_s: int) -> str:
        url: str = self.client.generate_presigned_url(
            "get_object",
            Params={"Bucket": self.bucket, "Key": self.key_for(sha256)},
            ExpiresIn=expires_s,
        )
        return url

    def delete(self, sha256: str) -> None:
        self.client.delete_object(Bucket=self.bucket, Key=self.key_for(sha256))

    def check(self) -> None:
        key = f"{self.staging_prefix}health-{uuid.uuid4().hex}"
        self.client.put_object(Bucket=self.bucket, Key=key, Body=b"ok")
        self.client.delete_object(Bucket=self.bucket, Key=key)

    def published(self) -> Iterator[tuple[str, float]]:
        pages = self.client.get_paginator("list_objects_v2").paginate(
            Bucket=self.bucket, Prefix=self.prefix
        )
        for page in pages:
            for obj in page.get("Contents", []):
                key = obj["Key"][len(self.prefix) :]
                name = key.rsplit("/", 1)[-1]
                if key.startswith(".staging/") or not is_sha256(name):
                    continue
                if key != f"{name[:2]}/{name[2:4]}/{name}":
                    continue
                yield name, obj["LastModified"].timestamp()

    def sweep_stale(self, older_than_s: float) -> int:
        """Abort multipart uploads and delete staging objects older than `older_than_s`."""
        cutoff = dt.datetime.now(dt.UTC) - dt.timedelta(seconds=older_than_s)
        removed = 0
        pages = self.client.get_paginator("list_multipart_uploads").paginate(
            Bucket=self.bucket, Prefix=self.staging_prefix
        )
        for page in pages:
            for up in page.get("Uploads", []):
                if up["Initiated"] < cutoff:
                    self.client.abort_multipart_upload(
                        Bucket=self.bucket, Key=up["Key"], UploadId=up["UploadId"]
                    )
                    removed += 1
        objects = self.client.get_paginator("list_objects_v2").paginate(
            Bucket=self.bucket, Prefix=self.staging_prefix
        )
        for page in objects:
            for obj in page.get("Contents", []):
                if obj["LastModified"] < cutoff:
                    self.client.delete_object(Bucket=self.bucket, Key=obj["Key"])
                    removed += 1
        return removed
