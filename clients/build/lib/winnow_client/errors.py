"""The error a failed request raises, carrying the server's status and error code."""

from __future__ import annotations

from typing import Any


class WinnowAPIError(Exception):
    def __init__(self, status: int, code: str, message: str, detail: Any = None) -> None:
        super().__init__(f"{status} {code}: {message}")
        self.status = status
        self.code = code
        self.message = message
        self.detail = detail
