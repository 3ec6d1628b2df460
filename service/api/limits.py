"""Per-key rate limits and the body-size limit for non-upload requests.

The rate limit is a token bucket per API key, per API process (each replica counts its own):
`WINNOW_RATE_LIMIT_PER_SECOND` tokens a second up to `WINNOW_RATE_LIMIT_BURST`. Admin keys are
not limited: they are the operator's. A limited request gets 429 with `Retry-After`.
"""

from __future__ import annotations

import json
import math
import threading
import time
from typing import Any

Scope = dict[str, Any]
Message = dict[str, Any]


class RateLimiter:
    def __init__(self, per_second: float, burst: int) -> None:
        self.per_second = per_second
        self.burst = max(1, burst)
        self._buckets: dict[str, tuple[float, float]] = {}  # key -> (tokens, last refill)
        self._lock = threading.Lock()

    def take(self, key_id: str) -> float | None:
        """Spend one token; None if allowed, else the seconds until one is available."""
        if self.per_second <= 0:
            return None
        now = time.monotonic()
        with self._lock:
            tokens, last = self._buckets.get(key_id, (float(self.burst), now))
            tokens = min(float(self.burst), tokens + (now - last) * self.per_second)
            if tokens < 1.0:
                self._buckets[key_id] = (tokens, now)
                return (1.0 - tokens) / self.per_second
            self._buckets[key_id] = (tokens - 1.0, now)
            if len(self._buckets) > 100_000:  # forget idle keys rather than grow forever
                self._buckets = {k: v for k, v in self._buckets.items() if now - v[1] < 60}
            return None


def retry_after(seconds: float) -> str:
    return str(max(1, math.ceil(seconds)))


class BodyLimit:
    """Refuse bodies over `max_bytes` with 413, except on the streaming upload routes.

    Bodies of other routes are small JSON; they are read here (at most max_bytes + one piece)
    and handed on whole, so an endless or huge chunked body never reaches a handler.
    """

    def __init__(self, app: Any, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    @staticmethod
    def _streams(scope: Scope) -> bool:
        method, path = str(scope.get("method", "")), str(scope.get("path", ""))
        return (method == "POST" and path in ("/episodes", "/episodes/batch")) or (
            method == "PATCH" and path.startswith("/uploads/")
        )

    async def __call__(self, scope: Scope, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope.get("method") in ("GET", "HEAD", "OPTIONS"):
            await self.app(scope, receive, send)
            return
        if self._streams(scope):
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        declared = headers.get(b"content-length", b"").decode() or None
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            await self._refuse(send)
            return
        body = bytearray()
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            body += message.get("body", b"")
            if len(body) > self.max_bytes:
                await self._refuse(send)
                return
            if not message.get("more_body", False):
                break
        sent = False

        async def replay() -> Message:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": bytes(body), "more_body": False}
            message: Message = await receive()
            return message

        await self.app(scope, replay, send)

    async def _refuse(self, send: Any) -> None:
        await _error(
            send,
            413,
            "payload_too_large",
            f"request bodies here are limited to {self.max_bytes} bytes "
            "(WINNOW_MAX_JSON_BYTES); upload episodes with POST /episodes or /uploads",
        )


class RejectNul:
    """422 for a NUL character in the path or query string: no name or value in Winnow holds
    one, PostgreSQL refuses them in text, and one in a filter must not become a 500."""

    def __init__(self, app: Any) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Any, send: Any) -> None:
        if scope["type"] == "http":
            raw = bytes(scope.get("query_string") or b"").lower()
            path = str(scope.get("path", ""))
            if b"%00" in raw or b"\x00" in raw or "\x00" in path:
                await _error(
                    send,
                    422,
                    "unprocessable",
                    "the path or query string holds a NUL character (%00)",
                )
                return
        await self.app(scope, receive, send)


async def _error(send: Any, status: int, code: str, message: str) -> None:
    payload = json.dumps({"error": {"code": code, "message": message}}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(payload)).encode()),
            ],
        }
    )
    await send({"type": "http.response.body", "body": payload})
