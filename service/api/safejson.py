"""The default JSON response: never a non-JSON body, never a 500 for a stored value.

A float that is NaN or infinite has no JSON spelling. Computations are meant to turn those into
null where they are produced; this is the last line, so that a value that slipped through (a
new metric, an old row) costs one field, not the whole response.
"""

from __future__ import annotations

import json
import math
from typing import Any

from fastapi.responses import JSONResponse


def finite(value: Any) -> Any:
    """`value` with every non-finite float replaced by None (containers copied)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite(v) for v in value]
    return value


class SafeJSONResponse(JSONResponse):
    def render(self, content: Any) -> bytes:
        try:
            return super().render(content)
        except ValueError:  # "Out of range float values are not JSON compliant"
            return json.dumps(
                finite(content), ensure_ascii=False, allow_nan=False, separators=(",", ":")
            ).encode("utf-8")
