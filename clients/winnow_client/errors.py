"""The errors a failed request raises: one class per kind, each carrying the server's status,
error code and message (the server's `{"error": {"code", "message", "detail"}}`)."""

from __future__ import annotations

from typing import Any


class WinnowAPIError(Exception):
    def __init__(self, status: int, code: str, message: str, detail: Any = None) -> None:
        super().__init__(f"{status} {code}: {message}")
        self.status = status
        self.code = code
        self.message = message
        self.detail = detail


class BadRequest(WinnowAPIError):
    """400: the request or the file is wrong (invalid_mcap, checksum_mismatch, ...)."""


class Unauthorized(WinnowAPIError):
    """401: missing, invalid or revoked API key."""


class Forbidden(WinnowAPIError):
    """403: the key's role may not do this."""


class NotFound(WinnowAPIError):
    pass


class Conflict(WinnowAPIError):
    """409: e.g. an Idempotency-Key reused for other bytes, or a stale upload offset."""


class PayloadTooLarge(WinnowAPIError):
    pass


class Unprocessable(WinnowAPIError):
    """422: parameters the server cannot act on (a missing dataset, an unknown reason)."""


class RateLimited(WinnowAPIError):
    """429: retried automatically; raised once the retries are spent."""


class ServerError(WinnowAPIError):
    """5xx: retried automatically; raised once the retries are spent."""


class InsufficientStorage(ServerError):
    """507: the server's blob store is full."""


_BY_STATUS: dict[int, type[WinnowAPIError]] = {
    400: BadRequest,
    401: Unauthorized,
    403: Forbidden,
    404: NotFound,
    409: Conflict,
    413: PayloadTooLarge,
    422: Unprocessable,
    429: RateLimited,
    507: InsufficientStorage,
}


def error_for(status: int, code: str, message: str, detail: Any = None) -> WinnowAPIError:
    cls = _BY_STATUS.get(status) or (ServerError if status >= 500 else WinnowAPIError)
    return cls(status, code, message, detail)
