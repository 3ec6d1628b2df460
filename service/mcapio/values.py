"""Messages to float vectors: the rules live in `winnow_client.vectors`, shared with the client
so a trainer reads exactly the vectors the server scored. This module is the server's name for
them."""

from __future__ import annotations

from winnow_client.vectors import describe_rule, explain, is_clock, select, suspicious_dims, vector

__all__ = ["describe_rule", "explain", "is_clock", "select", "suspicious_dims", "vector"]
