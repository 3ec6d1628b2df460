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
decoder packages installed, as on the server. Each dataset's topics and fields come from the
manifest (`mappings`, what the server scored with) and messages become vectors by the same
rules the server uses (`winnow_client.vectors`), so `normalize=True` lines up with the
manifest's statistics. `images=<topic>` adds that topic's `sensor_msgs/Image` frames as
(H, W, C) uint8 arrays (ROS 2 or ROS 1 decoders needed).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import httpx
import numpy as np
import numpy.typing as npt

from winnow_client.client import WinnowClient
from winnow_client.join import DEFAULT_FILL, clock_offset, join, on_clock
from winnow_client.joints import Names, by_name, joint_names
from winnow_client.layout import arranged, without
from winnow_client.ops import raise_for
from winnow_client.rotations import continuous
from winnow_client.vectors import explain, select, time_ns, vector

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


def decoder_factories() -> list[Any]:
    """The installed `mcap-*-support` decoder factories (ROS 2, ROS 1, protobuf)."""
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


def decode_message(
    decoders: dict[int, Callable[[bytes], Any]],
    factories: list[Any],
    schema: Any,
    channel: Any,
    data: bytes,
) -> Any:
    """One message decoded: JSON natively, the rest by the first factory that knows its
    encoding (one decoder per channel, kept in `decoders`)."""
    if channel.message_encoding == "json":
        return json.loads(data)
    decoder = decoders.get(channel.id)
    if decoder is None:
        for factory in factories:
            decoder = factory.decoder_for(channel.message_encoding, schema)
            if decoder is not None:
                break
        if decoder is None:
            raise ValueError(
                f"{channel.topic}: no decoder for {channel.message_encoding!r}; "
                "install mcap-ros2-support, mcap-ros1-support or mcap-protobuf-support"
            )
        decoders[channel.id] = decoder
    return decoder(data)


@dataclass(frozen=True)
class TopicMap:
    """Where a dataset's actions and observations live (a manifest's `mappings` entry)."""

    action_topic: str = "/action"
    action_field: str | None = None
    observation_topic: str = "/observation/state"
    observation_field: str | None = None
    # The dataset's dimension orders (winnow_client.layout); None: read as each file lists them.
    action_names: tuple[str, ...] | None = None
    observation_names: tuple[str, ...] | None = None
    # (topic, field, fill) joined onto each role's steps (winnow_client.join).
    action_join: tuple[tuple[str, str | None, str | None], ...] = ()
    observation_join: tuple[tuple[str, str | None, str | None], ...] = ()
    # Dimension names left out of each role (the dataset's `drop`).
    action_drop: tuple[str, ...] = ()
    observation_drop: tuple[str, ...] = ()
    # Each role's clock (the dataset's `clock`): None for log time.
    action_clock: str | None = None
    observation_clock: str | None = None

    @classmethod
    def of(cls, body: Mapping[str, Any] | None) -> TopicMap:
        if not body:
            return cls()
        a, o = body.get("action") or {}, body.get("observation") or {}

        def joined(role: Mapping[str, Any]) -> tuple[tuple[str, str | None, str | None], ...]:
            return tuple(
                (j["topic"], j.get("field"), j.get("fill")) for j in role.get("join") or []
            )

        return cls(
            a.get("topic") or "/action",
            a.get("field"),
            o.get("topic") or "/observation/state",
            o.get("field"),
            tuple(a["names"]) if a.get("names") else None,
            tuple(o["names"]) if o.get("names") else None,
            joined(a),
            joined(o),
            tuple(a.get("drop") or ()),
            tuple(o.get("drop") or ()),
            a.get("clock"),
            o.get("clock"),
        )


_MAGIC = b"\x89MCAP0\r\n"
_TAIL = 9 + 20 + len(_MAGIC)  # the Footer record (opcode, length, 20 bytes) and the magic


def messages(f: IO[bytes], topics: Iterable[str] | None = None) -> Iterator[tuple[Any, Any, Any]]:
    """(schema, channel, message) of the file's messages on `topics` (all: None), in file
    order. A file cut short (a recorder that crashed; the server stores one only when its
    upload accepted that) is read front to back up to its last whole record, as the server
    reads it: the messages of a chunk cut in two are lost on both sides alike."""
    from mcap.exceptions import EndOfFile
    from mcap.reader import NonSeekingReader, make_reader

    if _whole(f):
        yield from make_reader(f).iter_messages(topics=topics, log_time_order=False)
        return
    try:
        yield from NonSeekingReader(f).iter_messages(topics=topics, log_time_order=False)
    except EndOfFile:
        return


def metadata(f: IO[bytes]) -> Iterator[Any]:
    """The file's Metadata records; those of a file cut short up to its cut (`messages`)."""
    from mcap.exceptions import EndOfFile
    from mcap.reader import NonSeekingReader, make_reader

    if _whole(f):
        yield from make_reader(f).iter_metadata()
        return
    try:
        yield from NonSeekingReader(f).iter_metadata()
    except EndOfFile:
        return


def _whole(f: IO[bytes]) -> bool:
    """Whether the file ends with a Footer record and the closing magic; rewinds it."""
    size = f.seek(0, 2)
    f.seek(max(0, size - _TAIL))
    tail = f.read(_TAIL)
    f.seek(0)
    return len(tail) == _TAIL and tail[0] == 0x02 and tail[-len(_MAGIC) :] == _MAGIC


Source = tuple[str, str | None, str | None]  # (topic, field, clock)
# A topic joined onto a role: (topic, field) or (topic, field, fill) (winnow_client.join).
Joined = tuple[str, str | None] | tuple[str, str | None, str | None]


def decode(
    path: Path,
    action_topic: str = "/action",
    observation_topic: str = "/observation/state",
    image_topic: str | None = None,
    *,
    action_field: str | None = None,
    observation_field: str | None = None,
    action_names: Sequence[str] | None = None,
    observation_names: Sequence[str] | None = None,
    action_join: Sequence[Joined] = (),
    observation_join: Sequence[Joined] = (),
    action_drop: Sequence[str] = (),
    observation_drop: Sequence[str] = (),
    action_clock: str | None = None,
    observation_clock: str | None = None,
) -> tuple[npt.NDArray[np.int64], F64, F64 | None, list[npt.NDArray[np.uint8]] | None]:
    """(times of the actions, actions, observations, images) of one MCAP file.

    Messages are taken in log-time order, as the server does. `action_names` and
    `observation_names` are the dataset's dimension orders (a manifest's `mappings`): each
    stream is read in its order by name, and one that names other dimensions is a ValueError
    (winnow_client.layout). `action_join` / `observation_join`: (topic, field[, fill]) joined
    onto the role's steps (winnow_client.join); `action_drop` / `observation_drop`: dimension
    names left out; `action_clock` / `observation_clock`: the steps' clock (None or
    "log_time", "publish_time", or a field path to a time such as "header.stamp"; joined
    topics' log times are put on it by the main topic's offset, `join.clock_offset`).
    """
    fills: dict[tuple[str, Source], str] = {}
    roles: dict[str, list[Source]] = {
        "action": [(action_topic, action_field, action_clock)],
        "observation": [(observation_topic, observation_field, observation_clock)],
    }
    for r, joined_ in (("action", action_join), ("observation", observation_join)):
        for j in joined_:
            joined_src: Source = (j[0], j[1], None)
            roles[r].append(joined_src)
            fills[(r, joined_src)] = (j[2] if len(j) > 2 else None) or DEFAULT_FILL[r]
    sources = list(dict.fromkeys(src for srcs in roles.values() for src in srcs))
    by_topic: dict[str, list[Source]] = {}
    for src in sources:
        by_topic.setdefault(src[0], []).append(src)
    rows: dict[Source, list[tuple[int, list[float], Names | None]]] = {s: [] for s in sources}
    logged: dict[Source, list[int]] = {s: [] for s in sources}  # log times, beside a clock's
    described: dict[Source, list[str]] = {}  # its dimension names, from a first message
    frames: list[tuple[int, npt.NDArray[np.uint8]]] = []
    wanted = set(by_topic) | ({image_topic} if image_topic else set())
    factories = decoder_factories()
    decoders: dict[int, Callable[[bytes], Any]] = {}
    with open(path, "rb") as f:
        for schema, channel, message in messages(f, sorted(wanted)):
            decoded = decode_message(decoders, factories, schema, channel, message.data)
            if channel.topic == image_topic:
                frames.append((message.log_time, _image(decoded)))
            name = schema.name if schema is not None else ""
            for src in by_topic.get(channel.topic, ()):
                selector = src[1]
                if src not in described:
                    with contextlib.suppress(KeyError, IndexError, TypeError):
                        described[src] = explain(decoded, name, selector).names or []
                rows[src].append(
                    (
                        message_time(message, decoded, src[2], channel.topic),
                        vector(decoded, name, selector),
                        joint_names(decoded, name, selector),
                    )
                )
                if src[2] not in (None, "log_time"):
                    logged[src].append(int(message.log_time))

    drops = {"action": action_drop, "observation": observation_drop}

    def role(r: str, names: Sequence[str] | None) -> tuple[npt.NDArray[np.int64], F64]:
        (main, *joined) = roles[r]
        t, values, dims = stream(rows[main], described.get(main, []))
        if joined:
            parts = []
            offset = clock_offset(
                np.asarray(logged[main], dtype=np.int64),
                np.asarray([item[0] for item in rows[main]], dtype=np.int64),
            )
            for src in joined:
                jt, jv, jn = stream(rows[src], described.get(src, []))
                parts.append((src[0], on_clock(jt, offset), jv, jn, fills[(r, src)]))
            assembled = join(t, values, dims, parts)
            values, dims = assembled.values, assembled.names
        if drops[r]:
            values, dims, _ = without(values, dims, drops[r])
        return t, _in_order(values, dims, names, main[0])

    act_t, acts = role("action", action_names)
    obs_t, obs = role("observation", observation_names)
    ordered_frames = sorted(frames, key=lambda item: item[0])  # stable: ties keep file order
    return (
        act_t,
        acts,
        obs if obs_t.size else None,
        [fr for _, fr in ordered_frames] if image_topic else None,
    )


def stacked(
    items: list[tuple[int, list[float], Names | None]],
) -> tuple[npt.NDArray[np.int64], F64]:
    """(times, values) of one topic's messages in log-time order, as the server reads them: a
    joint-state topic whose messages name different joints by joint name (`joints.by_name`)."""
    times, values, _ = stream(items, [])
    return times, values


def stream(
    items: list[tuple[int, list[float], Names | None]], described: Sequence[str]
) -> tuple[npt.NDArray[np.int64], F64, list[str]]:
    """`stacked` with the dimension names: the joints' where read by joint name, else
    `described` (what `vectors.explain` names in a message), or positions where those do not
    match the width, as the server names them."""
    times = np.asarray([t for t, _, _ in items], dtype=np.int64)
    joined = by_name(times, [n for _, _, n in items], [v for _, v, _ in items])
    if joined is not None:
        return joined.times, joined.values, joined.names
    order = np.argsort(times, kind="stable")  # ties keep file order
    values = np.asarray([items[i][1] for i in order.tolist()], dtype=np.float64)
    width = values.shape[1] if values.ndim == 2 else 0
    names = list(described) if len(described) == width else [f"[{i}]" for i in range(width)]
    values, _ = continuous(names, values)  # quaternions and angles, as the server reads them
    return times[order], values, names


def message_time(message: Any, decoded: Any, clock: str | None, topic: str) -> int:
    """The message's time on the mapped clock (as the server reads it)."""
    if clock is None or clock == "log_time":
        return int(message.log_time)
    if clock == "publish_time":
        return int(message.publish_time)
    try:
        return time_ns(select(decoded, clock))
    except (KeyError, IndexError, TypeError, AttributeError) as exc:
        why = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        raise ValueError(f"topic {topic!r}: clock field {clock!r}: {why}") from None


def _in_order(values: F64, names: list[str], wanted: Sequence[str] | None, topic: str) -> F64:
    out, _, f = arranged(values, names, wanted)
    if f.mismatch is not None:
        raise ValueError(
            f"topic {topic!r} does not fit the dataset's dimension order: {f.mismatch}"
        )
    return out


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
        action_topic: str | None = None,
        observation_topic: str | None = None,
        images: str | None = None,
    ) -> None:
        """`action_topic` / `observation_topic` override every dataset's mapping; by default
        each dataset's topics and fields come from the manifest (`mappings`), falling back to
        the convention's `/action` and `/observation/state` for manifests without them."""
        body: Mapping[str, Any] = (
            manifest if isinstance(manifest, Mapping) else json.loads(Path(manifest).read_text())
        )
        self.manifest = body
        self.entries: list[dict[str, Any]] = list(body["entries"])
        self.client = client
        self.cache = Cache(Path(cache_dir).expanduser(), max_cache_bytes)
        self.normalize = normalize
        self.overrides = (action_topic, observation_topic)
        self.images = images
        self.mappings = {name: TopicMap.of(m) for name, m in (body.get("mappings") or {}).items()}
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

    def mapping(self, dataset: str) -> TopicMap:
        m = self.mappings.get(dataset, TopicMap())
        for role, topic in zip(("action", "observation"), self.overrides, strict=True):
            if topic is not None:  # another topic: none of the dataset's settings apply
                unset: dict[str, Any] = {"field": None, "names": None, "join": ()}
                unset |= {"drop": (), "clock": None}
                changes = {f"{role}_{k}": v for k, v in unset.items()}
                m = dataclasses.replace(m, **{f"{role}_topic": topic, **changes})
        return m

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
        m = self.mapping(entry["dataset"])
        times, actions, obs, frames = decode(
            path,
            m.action_topic,
            m.observation_topic,
            self.images,
            action_field=m.action_field,
            observation_field=m.observation_field,
            action_names=m.action_names,
            observation_names=m.observation_names,
            action_join=m.action_join,
            observation_join=m.observation_join,
            action_drop=m.action_drop,
            observation_drop=m.observation_drop,
            action_clock=m.action_clock,
            observation_clock=m.observation_clock,
        )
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
