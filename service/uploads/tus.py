"""The tus 1.0 wire format: headers in, values out. Pure, so the protocol rules are testable
without a server. Spec: https://tus.io/protocols/resumable-upload (core, creation, checksum,
expiration, termination)."""

from __future__ import annotations

import base64
import binascii
import datetime as dt
import email.utils
import hashlib
from collections.abc import Callable
from typing import Any, Protocol, TypeVar

from winnow_client.models import EPISODE_FIELDS


class _HasHeaders(Protocol):
    headers: dict[str, str] | None


E = TypeVar("E", bound=_HasHeaders)

VERSION = "1.0.0"
TUS = {"Tus-Resumable": VERSION}
EXTENSIONS = "creation,checksum,expiration,termination"
# sha256 is what Winnow names files by; sha1 and md5 because existing clients (tuspy) send them.
CHECKSUMS: dict[str, Callable[[], Any]] = {
    "sha256": hashlib.sha256,
    "sha1": hashlib.sha1,
    "md5": hashlib.md5,
}
OFFSET_CONTENT_TYPE = "application/offset+octet-stream"
CHECKSUM_MISMATCH = 460  # the checksum extension's own status code

# Metadata keys that become episode fields, as in POST /episodes' query parameters.
EPISODE_KEYS = EPISODE_FIELDS
# Keys clients commonly send that Winnow accepts and ignores; `sha256` is checked on completion
# and `accept_truncated` ("true") is POST /episodes' parameter.
OTHER_KEYS = ("filename", "filetype", "name", "type", "sha256", "accept_truncated")


def accepts_truncated(meta: dict[str, str]) -> bool:
    """`accept_truncated` as POST /episodes takes it: "true" or "false" (absent: false)."""
    value = meta.get("accept_truncated", "false").strip().lower()
    if value not in ("true", "false"):
        raise ProtocolError(
            f"Upload-Metadata accept_truncated must be true or false, not {value!r}"
        )
    return value == "true"


class ProtocolError(ValueError):
    pass


def parse_metadata(header: str | None) -> dict[str, str]:
    """`key base64value,key2 base64value2,key3` → {key: value}; values must be UTF-8."""
    out: dict[str, str] = {}
    if not header or not header.strip():
        return out
    for pair in header.split(","):
        parts = pair.strip().split(" ")
        if not parts[0] or len(parts) > 2:
            raise ProtocolError(f"Upload-Metadata: malformed pair {pair.strip()!r}")
        key = parts[0]
        if key in out:
            raise ProtocolError(f"Upload-Metadata: key {key!r} given twice")
        value = ""
        if len(parts) == 2:
            try:
                value = base64.b64decode(parts[1], validate=True).decode("utf-8")
            except (binascii.Error, UnicodeDecodeError):
                raise ProtocolError(
                    f"Upload-Metadata: the value of {key!r} is not base64 of UTF-8 text"
                ) from None
        out[key] = value
    return out


def parse_checksum(header: str) -> tuple[str, bytes]:
    """`sha256 <base64 digest>` → (algorithm, digest)."""
    algorithm, _, encoded = header.strip().partition(" ")
    if algorithm not in CHECKSUMS:
        raise ProtocolError(
            f"Upload-Checksum: algorithm {algorithm!r} is not supported; "
            f"supported: {', '.join(CHECKSUMS)}"
        )
    try:
        digest = base64.b64decode(encoded.strip(), validate=True)
    except binascii.Error:
        raise ProtocolError("Upload-Checksum: the digest is not base64") from None
    if len(digest) != CHECKSUMS[algorithm]().digest_size:
        raise ProtocolError(f"Upload-Checksum: not a {algorithm} digest")
    return algorithm, digest


def parse_length(value: str | None, name: str) -> int:
    if value is None or not value.strip().isdigit():
        raise ProtocolError(f"{name} must be a non-negative integer")
    return int(value)


def http_date(t: dt.datetime) -> str:
    return email.utils.format_datetime(t.astimezone(dt.UTC), usegmt=True)


def tus_error(exc: E) -> E:
    """The error with the Tus-Resumable header every tus response carries."""
    exc.headers = {**TUS, **(exc.headers or {})}
    return exc
