"""Iterate a manifest's episodes as numpy arrays, downloading and caching their MCAP files.

    manifest = client.mix(T=0.5, n=10_000, seed=7)
    for ep in ManifestDataset(manifest, client, cache_dir="~/.cache/winnow", normalize=True):
        ep.actions      # (steps, action dims), float64
        ep.observations # (steps, state dims) or None

Files are cached by sha256 (`<cache_dir>/<sha256>.mcap`), verified after every download (a
mismatch is an error, never a silent bad file), and the cache is trimmed to `max_cache_bytes`
by least recent use. Entries whose `mcap_url` is absolute (presigned S3 URLs,
`GET /mix?urls=presigned`) are fetched without the API key; API paths go through `client`.

Decoding: JSON messages are read natively; ROS 2, ROS 1 and protobuf need the `mcap-*-support`
decoder packages installed, as on the server. A message's numbers are its `data` field when it
has one (the convention Winnow's recorder and converters write), else every numeric field in
order, skipping a top-level `header`. `images=<topic>` adds that topic's `sensor_msgs/Image`
frames as (H, W, C) uint8 arrays (ROS 2 or ROS 1 decoders needed).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import numpy.typing as npt

from winnow_client.client import WinnowClient
from winnow_client.ops import raise_for

F64 = npt.NDArray[np.float64]


@dataclass
class Episode:
    episode_id: str
    dataset: str
    task: str
    times_ns: npt.NDArray[np.int64]
    actions: F64
    observations: F64 | None
    images: list[npt.NDArray[np.uint8]] | None = None


def _numbers(obj: Any, out: list[float], top: bool = True) -> None:
    if isinstance(obj, bool | int | float) and not isinstance(obj, str):
        out.append(float(obj))
    elif isinstance(obj, str | bytes | bytearray):
        return
    elif isinstance(obj, Mapping):
        if top and "data" in obj:
            _numbers(obj["data"], out, False)
            return
        for k, v in obj.items():
            if not (top and k == "header"):
                _numbers(v, out, False)
    elif isinstance(obj, Sequence | np.ndarray):
        for v in obj:
            _numbers(v, out, False)
    else:
        fields = getattr(type(obj), "__slots__", None) or [
            f.name for f in getattr(getattr(obj, "DESCRIPTOR", None), "fields", [])
        ]
        if top and "data" in fields:
            _numbers(getattr(obj, "data"), out, False)  # noqa: B009 - slots read dynamically
            return
        for name in fields:
            if not name.startswith("_") and not (top and name == "header"):
                _numbers(getattr(obj, name), out, False)


def _decoders() -> list[Any]:
    found: list[Any] = []
    for module in ("mcap_ros2.decoder", "mcap_ros1.decoder", "mcap_protobuf.decoder"):
        with contextlib.suppress(ImportError):
            found.append(__import__(module, fromlist=["DecoderFactory"]).DecoderFactory())
    return found


def _image(msg: Any) -> npt.NDArray[np.uint8]:
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}.get(msg.encoding)
    if channels is None:
        raise ValueError(f"image encoding {msg.encoding!r} is not supported")
    frame = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    return frame.reshape(msg.height, msg.step)[:, : msg.width * channels].reshape(
        msg.height, msg.width, channels
    )


def decode(
    path: Path,
    action_topic: str = "/action",
    observation_topic: str = "/observation/state",
    image_topic: str | None = None,
) -> tuple[npt.NDArray[np.int64], F64, F64 | None, list[npt.NDArray[np.uint8]] | None]:
    """(times of the actions, actions, observations, images) of one MCAP file."""
    from mcap.reader import make_reader

    rows: dict[str, list[list[float]]] = {action_topic: [], observation_topic: []}
    times: list[int] = []
    frames: list[npt.NDArray[np.uint8]] = []
    wanted = {action_topic, observation_topic} | ({image_topic} if image_topic else set())
    factories = _decoders()
    decoders: dict[int, Callable[[bytes], Any]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(topics=sorted(wanted)):
            if channel.message_encoding == "json":
                decoded = json.loads(message.data)
            else:
                decoder = decoders.get(channel.id)
                if decoder is None:
                    for factory in factories:
                        decoder = factory.decoder_for(channel.message_encoding, schema)
                        if decoder is not None:
                            break
                    if decoder is None:
                        raise ValueError(
                            f"{channel.topic}: no decoder for {channel.message_encoding!r}; "
                            "install mcap-ros2-support, mcap-ros1-support or "
                            "mcap-protobuf-support"
                        )
                    decoders[channel.id] = decoder
                decoded = decoder(message.data)
            if channel.topic == image_topic:
                frames.append(_image(decoded))
                continue
            out: list[float] = []
            _numbers(decoded, out)
            rows[channel.topic].append(out)
            if channel.topic == action_topic:
                times.append(message.log_time)
    actions = np.asarray(rows[action_topic], dtype=np.float64)
    obs = rows[observation_topic]
    return (
        np.asarray(times, dtype=np.int64),
        actions,
        np.asarray(obs, dtype=np.float64) if obs else None,
        frames if image_topic else None,
    )


class Cache:
    """MCAP files by sha256, verified, trimmed by least recent use."""

    def __init__(self, root: Path, max_bytes: int) -> None:
        self.root = root
        self.max_bytes = max_bytes
        root.mkdir(parents=True, exist_ok=True)

    def path(self, sha256: str) -> Path:
        if len(sha256) != 64 or any(c not in "0123456789abcdef" for c in sha256):
            raise ValueError(f"not a sha256: {sha256!r}")
        return self.root / f"{sha256}.mcap"

    def get(self, sha256: str, fetch: Callable[[Path], None]) -> Path:
        path = self.path(sha256)
        if path.exists():
            os.utime(path)  # recently used
            return path
        tmp = path.with_suffix(".part")
        fetch(tmp)
        h = hashlib.sha256()
        with open(tmp, "rb") as f:
            while piece := f.read(1 << 20):
                h.update(piece)
        if h.hexdigest() != sha256:
            tmp.unlink(missing_ok=True)
            raise ValueError(f"downloaded file hashes to {h.hexdigest()}, not {sha256}")
        os.replace(tmp, path)
        self.trim(keep=path)
        return path

    def trim(self, keep: Path | None = None) -> None:
        files = sorted(self.root.glob("*.mcap"), key=lambda p: p.stat().st_mtime)
        total = sum(p.stat().st_size for p in files)
        for p in files:
            if total <= self.max_bytes:
                break
            if p != keep:
                total -= p.stat().st_size
                p.unlink(missing_ok=True)


class ManifestDataset:
    def __init__(
        self,
        manifest: Mapping[str, Any] | str | Path,
        client: WinnowClient | None = None,
        *,
        cache_dir: str | Path = "~/.cache/winnow",
        max_cache_bytes: int = 20 << 30,
        normalize: bool = False,
        action_topic: str = "/action",
        observation_topic: str = "/observation/state",
        images: str | None = None,
    ) -> None:
        body: Mapping[str, Any] = (
            manifest if isinstance(manifest, Mapping) else json.loads(Path(manifest).read_text())
        )
        self.manifest = body
        self.entries: list[dict[str, Any]] = list(body["entries"])
        self.client = client
        self.cache = Cache(Path(cache_dir).expanduser(), max_cache_bytes)
        self.normalize = normalize
        self.topics = (action_topic, observation_topic, images)
        self._stats = {
            name: (
                np.array([d["mean"] for d in s["per_dim"]], dtype=np.float64),
                np.array([d["std"] or 1.0 for d in s["per_dim"]], dtype=np.float64),
            )
            for name, s in (body.get("normalization") or {}).items()
            if s.get("per_dim")
        }
        if normalize and not self._stats:
            raise ValueError("the manifest carries no normalisation statistics (stats=false?)")

    def __len__(self) -> int:
        return len(self.entries)

    def _fetch(self, url: str) -> Callable[[Path], None]:
        def fetch(dest: Path) -> None:
            absolute = url.startswith(("http://", "https://"))
            if not absolute and self.client is None:
                raise ValueError(f"{url} is an API path: pass a WinnowClient")
            http = httpx.Client(timeout=120) if absolute else None
            stream = (http or self.client.http).stream("GET", url)  # type: ignore[union-attr]
            try:
                with stream as r:
                    if not r.is_success:
                        r.read()
                        raise_for(r)
                    with open(dest, "wb") as f:
                        for piece in r.iter_bytes():
                            f.write(piece)
            finally:
                if http is not None:
                    http.close()

        return fetch

    def load(self, entry: Mapping[str, Any]) -> Episode:
        path = self.cache.get(entry["sha256"], self._fetch(entry["mcap_url"]))
        times, actions, obs, frames = decode(path, *self.topics)
        if self.normalize:
            stats = self._stats.get(entry["dataset"])
            if stats is None:
                raise ValueError(f"no normalisation statistics for {entry['dataset']!r}")
            mean, std = stats
            if actions.shape[1] != mean.size:
                raise ValueError(
                    f"{entry['episode_id']}: {actions.shape[1]} dims, stats for {mean.size}"
                )
            actions = (actions - mean) / np.where(std > 0, std, 1.0)
        return Episode(
            entry["episode_id"],
            entry["dataset"],
            entry.get("task", ""),
            times,
            actions,
            obs,
            frames,
        )

    def __getitem__(self, i: int) -> Episode:
        return self.load(self.entries[i])

    def __iter__(self) -> Iterator[Episode]:
        for entry in self.entries:
            yield self.load(entry)
