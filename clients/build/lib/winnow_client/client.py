"""A small synchronous client: upload episodes, read them back."""

from __future__ import annotations

import hashlib
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx

from winnow_client.errors import WinnowAPIError

_PIECE = 1 << 20


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while piece := f.read(_PIECE):
            h.update(piece)
    return h.hexdigest()


def _pieces(path: Path) -> Iterator[bytes]:
    with open(path, "rb") as f:
        while piece := f.read(_PIECE):
            yield piece


class WinnowClient:
    def __init__(self, base_url: str, api_key: str, *, timeout: float = 60.0) -> None:
        self._http = httpx.Client(
            base_url=base_url,
            headers={"Authorization": f"Bearer {api_key}"},
            timeout=timeout,
        )

    def __enter__(self) -> WinnowClient:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _check(self, r: httpx.Response) -> httpx.Response:
        if r.is_success:
            return r
        try:
            err = r.json()["error"]
            raise WinnowAPIError(r.status_code, err["code"], err["message"], err.get("detail"))
        except (ValueError, KeyError, TypeError):
            raise WinnowAPIError(r.status_code, "http_error", r.text[:500]) from None

    def upload(self, source: Path | bytes, **metadata: str | bool | None) -> dict[str, Any]:
        """Upload one MCAP episode; safe to retry (the sha256 is the idempotency key)."""
        if isinstance(source, bytes):
            sha, body, size = hashlib.sha256(source).hexdigest(), source, len(source)
            content: Any = body
        else:
            sha, size = sha256_file(source), source.stat().st_size
            content = _pieces(source)
        params = {
            k: (str(v).lower() if isinstance(v, bool) else v)
            for k, v in metadata.items()
            if v is not None
        }
        r = self._http.post(
            "/episodes",
            params=params,
            content=content,
            headers={
                "Content-Type": "application/octet-stream",
                "Content-Length": str(size),
                "X-Content-SHA256": sha,
                "Idempotency-Key": sha,
            },
        )
        result: dict[str, Any] = self._check(r).json()
        return result

    def episode(self, episode_id: str) -> dict[str, Any]:
        result: dict[str, Any] = self._check(self._http.get(f"/episodes/{episode_id}")).json()
        return result

    def episodes(self, **filters: str | int | None) -> Iterator[dict[str, Any]]:
        params = {k: v for k, v in filters.items() if v is not None}
        while True:
            page = self._check(self._http.get("/episodes", params=params)).json()
            yield from page["items"]
            if not page["next_cursor"]:
                return
            params["cursor"] = page["next_cursor"]

    def download(self, episode_id: str, dest: Path) -> Path:
        with self._http.stream("GET", f"/episodes/{episode_id}/mcap") as r:
            if not r.is_success:
                r.read()
                self._check(r)
            with open(dest, "wb") as f:
                for piece in r.iter_bytes():
                    f.write(piece)
        return dest

    def wait_until_scored(self, episode_id: str, timeout_s: float = 60.0) -> dict[str, Any]:
        """Poll until the episode is scored or failed, or the deadline passes."""
        deadline = time.monotonic() + timeout_s
        while True:
            episode = self.episode(episode_id)
            if episode["status"] in ("scored", "failed") or time.monotonic() > deadline:
                return episode
            time.sleep(0.25)
