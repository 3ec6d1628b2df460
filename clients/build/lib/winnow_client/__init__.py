"""Python client for Winnow. Depends on httpx only, not on the server."""

from winnow_client.client import WinnowClient
from winnow_client.errors import WinnowAPIError

__all__ = ["WinnowAPIError", "WinnowClient"]
