"""The error tree. Every error a request can meet carries its HTTP status and a stable code.

One handler (`install_handlers`) turns them into `{"error": {"code", "message", "detail"}}`;
the client library mirrors the same codes.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException


class WinnowError(Exception):
    status_code = 500
    code = "internal_error"

    def __init__(self, message: str, *, detail: Any = None, headers: dict[str, str] | None = None):
        super().__init__(message)
        self.message = message
        self.detail = detail
        self.headers = headers


class BadRequest(WinnowError):
    status_code = 400
    code = "bad_request"


class InvalidMcap(BadRequest):
    code = "invalid_mcap"


class InvalidArchive(BadRequest):
    code = "invalid_archive"


class ChecksumMismatch(BadRequest):
    code = "checksum_mismatch"


class Unauthorized(WinnowError):
    status_code = 401
    code = "unauthorized"


class Forbidden(WinnowError):
    status_code = 403
    code = "forbidden"


class NotFound(WinnowError):
    status_code = 404
    code = "not_found"


class Conflict(WinnowError):
    status_code = 409
    code = "conflict"


class IdempotencyKeyReused(Conflict):
    code = "idempotency_key_reused"


class Gone(WinnowError):
    status_code = 410
    code = "gone"


class PreconditionFailed(WinnowError):
    status_code = 412
    code = "precondition_failed"


class Locked(WinnowError):
    status_code = 423
    code = "locked"


class UploadChecksumMismatch(WinnowError):
    """tus's checksum extension answers a chunk that hashes differently with 460."""

    status_code = 460
    code = "checksum_mismatch"


class PayloadTooLarge(WinnowError):
    status_code = 413
    code = "payload_too_large"


class UnsupportedMediaType(WinnowError):
    status_code = 415
    code = "unsupported_media_type"


class Unprocessable(WinnowError):
    status_code = 422
    code = "unprocessable"


class RangeNotSatisfiable(WinnowError):
    status_code = 416
    code = "range_not_satisfiable"


class TooManyRequests(WinnowError):
    status_code = 429
    code = "rate_limited"


class InsufficientStorage(WinnowError):
    status_code = 507
    code = "insufficient_storage"


class StorageUnavailable(WinnowError):
    status_code = 503
    code = "storage_unavailable"


class ErrorDetail(BaseModel):
    code: str = Field(description="stable, machine-readable")
    message: str = Field(description="for people: what went wrong and what to do")
    detail: Any = None


class ErrorOut(BaseModel):
    error: ErrorDetail


# Documented on every route, so the OpenAPI schema describes what the API really answers.
ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    status: {"model": ErrorOut, "description": text}
    for status, text in {
        400: "bad request",
        401: "missing, invalid or revoked API key",
        403: "the key's role may not do this",
        404: "not found",
        409: "conflict",
        413: "body too large",
        415: "unsupported media type",
        422: "invalid parameters",
        429: "rate limited; see Retry-After",
        500: "internal error",
        503: "storage or database unavailable",
        507: "no space left on the blob store",
    }.items()
}


def _body(code: str, message: str, detail: Any = None) -> dict[str, Any]:
    err: dict[str, Any] = {"code": code, "message": message}
    if detail is not None:
        err["detail"] = detail
    return {"error": err}


def install_handlers(app: FastAPI) -> None:
    @app.exception_handler(WinnowError)
    async def _winnow(_: Request, exc: WinnowError) -> JSONResponse:
        return JSONResponse(
            _body(exc.code, exc.message, exc.detail), exc.status_code, headers=exc.headers
        )

    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        problems = [{"loc": list(e.get("loc", ())), "msg": e.get("msg", "")} for e in exc.errors()]
        summary = "; ".join(f"{'.'.join(map(str, p['loc']))}: {p['msg']}" for p in problems)
        return JSONResponse(_body("validation_error", summary, problems), 422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        code = {404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
        return JSONResponse(
            _body(code, str(exc.detail)), exc.status_code, headers=getattr(exc, "headers", None)
        )
