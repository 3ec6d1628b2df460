"""Episode files for tests, written with the real mcap writers."""

from __future__ import annotations

import io
from typing import Any

import numpy as np

from service.mcapio.write import ExtraTopic, write_episode

UNPARSEABLE_CAMERA = ExtraTopic(
    topic="/camera/rgb",
    schema_name="sensor_msgs/msg/Image",
    schema_encoding="ros2msg",
    schema_data=b"this is {{ not a ros2 message definition",
    message_encoding="cdr",
    payload=b"\xff" * 512,
    every=3,
)


def actions(n: int = 40, dims: int = 7, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, dims))


def episode_bytes(
    n: int = 40,
    *,
    metadata: dict[str, str] | None = None,
    seed: int = 0,
    **kw: Any,
) -> bytes:
    buf = io.BytesIO()
    a = actions(n, seed=seed)
    write_episode(
        buf,
        actions=a,
        observations=a[:, :3] * 2,
        metadata={"dataset": "pick", "task": "pick"} if metadata is None else metadata,
        **kw,
    )
    return buf.getvalue()
