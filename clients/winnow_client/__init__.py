"""Python client for Winnow: sync and async SDK, resumable uploads and the `winnow-client` CLI.

Depends on httpx only, not on the server.
"""

from winnow_client.client import AsyncWinnowClient, WinnowClient
from winnow_client.errors import (
    BadRequest,
    Conflict,
    Forbidden,
    NotFound,
    RateLimited,
    ServerError,
    Unauthorized,
    Unprocessable,
    WinnowAPIError,
)

__all__ = [
    "AsyncWinnowClient",
    "BadRequest",
    "Conflict",
    "Forbidden",
    "NotFound",
    "RateLimited",
    "ServerError",
    "Unauthorized",
    "Unprocessable",
    "WinnowAPIError",
    "WinnowClient",
]
