"""rosbag2 bag folders: one recording, so one episode, however many files it was split into.

`ros2 bag record -s mcap` writes a folder: `<name>_0.mcap`, `<name>_1.mcap`, ... (a new file
at each `--max-bag-size` / `--max-bag-duration` split) and, when the recording stops, a
`metadata.yaml` that lists them in order and holds the `--custom-data` key/values. Sent file
by file, a split recording would become several short episodes, each missing what the others
hold (its success, its start, its end), and the custom data would be lost.

So a bag folder is written as one MCAP: every file's schemas, channels, messages (file after
file, each in log-time order), Metadata records and attachments, zstd-compressed, with the
custom data as a `rosbag2_custom_data` Metadata record (rosbag2's MCAP plugin keeps only
`ROS_DISTRO` in the files themselves). A bag of one plain file without custom data needs no
rewrite: it is sent as recorded.
"""

from __future__ import annotations

import hashlib
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from winnow_client.ops import atomic_file, looks_complete

METADATA = "metadata.yaml"
CUSTOM_DATA_RECORD = "rosbag2_custom_data"
MAX_METADATA_BYTES = 16 << 20  # rosbag2's for thousands of files and topics is far less
_ROOT = "rosbag2_bagfile_information"


class BagError(ValueError):
    """A bag folder that cannot be sent as one episode, and why."""


@dataclass(frozen=True)
class Bag:
    folder: Path
    files: tuple[Path, ...]  # in recording order
    custom_data: dict[str, str]
    compressed: bool  # rosbag2's file compression: each file is a zstd stream of an MCAP

    @property
    def as_recorded(self) -> Path | None:
        """The one file to send as it is, when nothing needs rewriting."""
        if len(self.files) == 1 and not self.custom_data and not self.compressed:
            return self.files[0]
        return None

    @property
    def size(self) -> int:
        return sum(f.stat().st_size for f in self.files)

    def key(self) -> str:
        """Changes when the bag does: its metadata and each file's name, size and mtime."""
        h = hashlib.sha256((self.folder / METADATA).read_bytes())
        for f in self.files:
            st = f.stat()
            h.update(f"\0{f.name}\0{st.st_size}\0{st.st_mtime_ns}".encode())
        return h.hexdigest()


def is_bag(folder: Path) -> bool:
    """A folder whose metadata.yaml is rosbag2's (another tool's file of that name is not)."""
    try:
        with open(folder / METADATA, "rb") as f:
            return _ROOT.encode() in f.read(4096)
    except OSError:
        return False


def ready(folder: Path) -> bool:
    """Whether a bag's recording has stopped: rosbag2 writes metadata.yaml on closing, and
    every file it lists is there and ends with the MCAP magic (or is a compressed file)."""
    try:
        bag = read_bag(folder)
    except BagError:
        return False
    return all(f.name.endswith(".zstd") or looks_complete(f) for f in bag.files)


def split_file(path: Path) -> bool:
    """Named as rosbag2 names a bag's files, `<folder>/<folder>_<n>.mcap`: while it records,
    the folder has no metadata.yaml yet, and the file is not an episode on its own."""
    stem = path.name.removesuffix(".zstd").removesuffix(".mcap")
    head, _, n = stem.rpartition("_")
    return n.isdigit() and head == path.parent.name


def read_bag(folder: Path) -> Bag:
    """The bag in `folder` (which holds a metadata.yaml); BagError says why it cannot be sent."""
    import yaml

    path = folder / METADATA
    try:
        if path.stat().st_size > MAX_METADATA_BYTES:
            raise BagError(f"{path} is over {MAX_METADATA_BYTES >> 20} MiB: not rosbag2's")
        # Every scalar as the string it is: custom data are strings to rosbag2, which writes
        # them unquoted (`robot_id: 007`, `success: true` stay "007" and "true").
        doc = yaml.load(path.read_text(), Loader=yaml.BaseLoader)
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise BagError(f"{path} cannot be read: {exc}") from None
    info = doc.get(_ROOT) if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"{path} is not a rosbag2 metadata file (no {_ROOT})")
    storage = str(info.get("storage_identifier") or "")
    if storage != "mcap":
        raise BagError(
            f"{folder} is a rosbag2 bag in {storage or 'an unnamed'} storage, not MCAP: "
            "convert it first (`ros2 bag convert` with storage_id: mcap)"
        )
    mode = str(info.get("compression_mode") or "").lower()
    if mode == "message":
        raise BagError(f"{folder} uses rosbag2's per-message compression, which MCAP bags lack")
    fmt = str(info.get("compression_format") or "").lower()
    if mode == "file" and fmt != "zstd":
        raise BagError(f"{folder} is compressed with {fmt!r}; only zstd is read")
    names = info.get("relative_file_paths")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise BagError(f"{path} lists no files (relative_file_paths)")
    files = tuple(_locate(folder, str(n)) for n in names)
    custom = info.get("custom_data") or {}
    if custom in ("~", "null"):  # yaml-cpp's empty map
        custom = {}
    if not isinstance(custom, dict) or not all(isinstance(v, str) for v in custom.values()):
        raise BagError(f"{path}: custom_data is not a mapping of strings, as rosbag2 writes it")
    return Bag(
        folder=folder,
        files=files,
        custom_data={str(k): str(v) for k, v in custom.items()},
        compressed=mode == "file",
    )


def _locate(folder: Path, name: str) -> Path:
    # Older rosbag2 releases wrote paths with the bag's folder in front.
    for candidate in (folder / name, folder / Path(name).name):
        if candidate.is_file():
            return candidate
    raise BagError(f"{folder}: {name}, listed in {METADATA}, is missing")


def write_episode(bag: Bag, out: Path) -> None:
    """The bag as one MCAP file at `out`, written beside it under another name and renamed
    when complete, so `out` is never a half-written file. Its header's library names what
    wrote it and from what (the episode's `mcap_library`)."""
    n = len(bag.files)
    library = f"winnow-client, from rosbag2 bag {bag.folder.name} ({n} file{'s' if n > 1 else ''})"
    from mcap.exceptions import McapError
    from mcap.writer import CompressionType, Writer

    with atomic_file(out, ".winnow-bag-") as sink:
        w = Writer(sink, compression=CompressionType.ZSTD)
        merger = _Merger(w)
        for i, f in enumerate(bag.files):
            try:
                with _opened(f, bag.compressed, out.parent) as src:
                    merger.add(src, first=i == 0, library=library)
            except (McapError, OSError, ValueError, EOFError) as exc:
                raise BagError(f"{f} cannot be read as MCAP: {exc}") from None
        if bag.custom_data:
            w.add_metadata(CUSTOM_DATA_RECORD, bag.custom_data)
        w.finish()  # type: ignore[no-untyped-call]


@contextmanager
def _opened(path: Path, compressed: bool, scratch: Path) -> Iterator[IO[bytes]]:
    if not compressed:
        with open(path, "rb") as f:
            yield f
        return
    import zstandard

    # The reader seeks (summary, chunk indexes), so the stream is inflated to a scratch file.
    with tempfile.TemporaryFile(dir=scratch) as tmp, open(path, "rb") as f:
        try:
            zstandard.ZstdDecompressor().copy_stream(f, tmp)
        except zstandard.ZstdError as exc:
            raise ValueError(f"not a zstd stream: {exc}") from None
        tmp.seek(0)
        yield tmp


class _Merger:
    """Registers each distinct schema, and each topic's channel, once across the files."""

    def __init__(self, writer: Any) -> None:
        self.w = writer
        self.schemas: dict[tuple[str, str, bytes], int] = {}
        self.channels: dict[tuple[str, str, int], int] = {}
        self.records: set[tuple[str, tuple[tuple[str, str], ...]]] = set()

    def add(self, src: IO[bytes], *, first: bool, library: str) -> None:
        from mcap.reader import make_reader

        reader = make_reader(src)
        if first:
            self.w.start(profile=reader.get_header().profile, library=library)
        ids: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            out = ids.get(channel.id)
            if out is None:
                out = ids[channel.id] = self._channel(schema, channel)
            self.w.add_message(
                out, message.log_time, message.data, message.publish_time, message.sequence
            )
        for record in reader.iter_metadata():
            key = (record.name, tuple(sorted(record.metadata.items())))
            if key not in self.records:  # rosbag2 writes its own record into every file
                self.records.add(key)
                self.w.add_metadata(record.name, dict(record.metadata))
        for a in reader.iter_attachments():
            self.w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)

    def _channel(self, schema: Any, channel: Any) -> int:
        schema_id = 0
        if schema is not None:
            skey = (schema.name, schema.encoding, bytes(schema.data))
            if skey not in self.schemas:
                self.schemas[skey] = self.w.register_schema(*skey)
            schema_id = self.schemas[skey]
        # One channel per topic: each split file declares it again.
        ckey = (channel.topic, channel.message_encoding, schema_id)
        if ckey not in self.channels:
            self.channels[ckey] = self.w.register_channel(
                channel.topic, channel.message_encoding, schema_id, dict(channel.metadata)
            )
        return self.channels[ckey]
