"""MCAP files on disk as export sources, read with the mcap library alone (no server):
`winnow-client convert mcap-to-lerobot DIR --out OUT`.

Actions and states become vectors by the rules the server uses (`winnow_client.vectors`);
every topic with an image schema is a camera (compressed frames keep their bytes, raw frames
are encoded as PNG). The task comes from the file's `episode` Metadata record (or `--task`).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from winnow_client.export.source import Camera, SourceEpisode, camera_key, check_encoded
from winnow_client.export.writer import Planned
from winnow_client.joints import Names, joint_names
from winnow_client.layout import arranged, without
from winnow_client.vectors import explain, vector

COMPRESSED = ("CompressedImage",)
RAW = ("sensor_msgs/msg/Image", "sensor_msgs/Image", "foxglove.RawImage")


def _is_camera(schema: str) -> bool:
    return schema.endswith(COMPRESSED) or schema in RAW


def _frame(schema: str, msg: Any) -> bytes:
    def get(k: str) -> Any:
        return msg[k] if isinstance(msg, dict) else getattr(msg, k)

    data = get("data")
    if isinstance(data, str):
        import base64

        data = base64.b64decode(data)
    data = bytes(data)
    if schema.endswith(COMPRESSED):
        return check_encoded(data)
    from PIL import Image

    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}[str(get("encoding"))]
    h, w, step = int(get("height")), int(get("width")), int(get("step"))
    img = np.frombuffer(data, np.uint8)[: h * step].reshape(h, step)[:, : w * channels]
    img = img.reshape(h, w, channels)
    if str(get("encoding")).startswith("bgr"):
        img = img[:, :, [2, 1, 0]]
    if channels == 1:
        img = np.repeat(img, 3, axis=2)
    out = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(img[:, :, :3])).save(out, "PNG", compress_level=1)
    return out.getvalue()


@dataclass
class Order:
    """A conversion's dimension order per feature (`action`, `observation.state`), pinned from
    the first episode read, as the server pins a dataset's (winnow_client.layout): a later
    file listing the same joints in another order is read in it, one naming other
    dimensions is skipped with the reason. `names` is the writer's (`Options.names`), so the
    dataset's features carry them."""

    names: dict[str, list[str]] = field(default_factory=dict)

    def fit(self, key: str, values: np.ndarray, names: list[str]) -> np.ndarray:
        if not values.size:
            return values
        wanted = self.names.setdefault(key, list(names))
        out, _, f = arranged(values, names, wanted)
        if f.mismatch is not None:
            raise ValueError(
                f"its {key} does not fit the dimension order of the first episode: {f.mismatch}"
            )
        return out


def read(
    path: Path,
    action_topic: str = "/action",
    observation_topic: str = "/observation/state",
    task: str | None = None,
    order: Order | None = None,
    clock: str | None = None,
    fields: dict[str, str | None] | None = None,
    drop: dict[str, Sequence[str]] | None = None,
) -> SourceEpisode:
    """`clock`: the streams' clock, as a dataset's `action_clock` (None: log time); `fields`:
    the field read per topic (`feedback.velocities`), as `action_field`; `drop`: dimensions
    left out per topic, by name, as `action_drop`."""
    from winnow_client.dataset import (
        decode_message,
        decoder_factories,
        message_time,
        messages,
        metadata,
        stream,
    )

    factories = decoder_factories()
    decoders: dict[int, Callable[[bytes], Any]] = {}
    rows: dict[str, list[tuple[int, list[float], Names | None]]] = {
        action_topic: [],
        observation_topic: [],
    }
    described: dict[str, list[str]] = {}  # topic -> its dimension names, from a first message
    cams: dict[str, list[tuple[int, bytes]]] = {}
    errors: dict[str, int] = {}
    meta: dict[str, str] = {}
    with open(path, "rb") as f:
        for record in metadata(f):
            if record.name == "episode":
                meta = dict(record.metadata)
        for schema, channel, message in messages(f):
            name = schema.name if schema is not None else ""
            camera = _is_camera(name)
            if channel.topic not in rows and not camera:
                continue
            msg = decode_message(decoders, factories, schema, channel, message.data)
            if camera:
                try:
                    cams.setdefault(channel.topic, []).append((message.log_time, _frame(name, msg)))
                except (ValueError, KeyError):
                    errors[channel.topic] = errors.get(channel.topic, 0) + 1
                continue
            selector = (fields or {}).get(channel.topic)
            if channel.topic not in described:
                with contextlib.suppress(KeyError, IndexError, TypeError):
                    described[channel.topic] = explain(msg, name, selector).names or []
            try:
                values = vector(msg, name, selector)
            except (KeyError, IndexError, TypeError) as exc:
                raise ValueError(f"topic {channel.topic!r}, field {selector!r}: {exc}") from None
            rows[channel.topic].append(
                (
                    message_time(message, msg, clock, channel.topic),
                    values,
                    joint_names(msg, name, selector),
                )
            )

    def arrays(items: list[tuple[int, Any]]) -> tuple[np.ndarray, list[Any]]:
        items.sort(key=lambda x: x[0])
        return np.array([t for t, _ in items], dtype=np.int64), [v for _, v in items]

    act_t, act, act_names = stream(rows[action_topic], described.get(action_topic, []))
    obs_t, obs, obs_names = stream(rows[observation_topic], described.get(observation_topic, []))
    if drop:
        act, act_names, _ = without(act, act_names, drop.get(action_topic, ()))
        obs, obs_names, _ = without(obs, obs_names, drop.get(observation_topic, ()))
    if order is not None:
        act = order.fit("action", act, act_names)
        obs = order.fit("observation.state", obs, obs_names)
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    ep = SourceEpisode(
        key=path.stem,
        task=task if task is not None else meta.get("task", ""),
        action_ns=act_t,
        action=act.reshape(len(act), -1) if act.size else np.empty((0, 0)),
        state_ns=obs_t if obs.size else None,
        state=obs.reshape(len(obs), -1) if obs.size else None,
        provenance={
            "episode_id": path.stem,
            "sha256": sha,
            **{k: meta.get(k, "") for k in ("dataset", "robot_id", "operator")},
        },
        sha256=sha,
        group=meta.get("robot_id", ""),
    )
    for topic, frames in cams.items():
        t, data = arrays(frames)
        ep.cameras[camera_key(topic)] = Camera(t, data, errors.get(topic, 0))
    return ep


def planned(paths: list[Path], order: Order | None = None, **kwargs: Any) -> list[Planned]:
    def load(p: Path) -> Callable[[], SourceEpisode]:
        return lambda: read(p, order=order, **kwargs)

    return [Planned(p.stem, "", "", load(p)) for p in paths]
