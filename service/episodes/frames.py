"""One camera frame of a stored episode, as a JPEG thumbnail: the frame nearest a time on the
action plots' axis (seconds from the first action message), cached in the blob store."""

from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError

from service.datasets.repository import get_config, mapping_of
from service.db.engine import reading, transaction
from service.db.models import Episode, FrameThumbnail
from service.errors import NotFound, Unprocessable
from service.mcapio.decode import DecodeError, decode_episode
from service.mcapio.images import NoFrame, frame_near
from service.mcapio.reader import Limits
from service.runtime import Runtime

WINDOW_NS = 2_000_000_000  # chunks within this of the asked time are read first


@dataclass(frozen=True)
class Frame:
    jpeg: bytes
    t_s: float  # the frame's time on the plots' axis
    frame_ns: int


def _origin(rt: Runtime, episode: Episode, limits: Limits) -> int:
    """The first action's log time: stored at scoring, else decoded now."""
    first = ((episode.decoding or {}).get("action") or {}).get("first_ns")
    if isinstance(first, int):
        return first
    with reading(rt.factory) as s:
        mapping = mapping_of(get_config(s, episode.dataset))
    with rt.blobs.local_file(episode.sha256) as path:
        decoded = decode_episode(path, mapping, limits)
    times = decoded.streams["action"].log_time_ns
    if not times.size:
        raise Unprocessable(f"episode {episode.id} has no action messages to time frames by")
    return int(times[0])


def _thumbnail(data: bytes, width: int) -> bytes:
    from PIL import Image

    with Image.open(io.BytesIO(data)) as im:
        if im.format == "JPEG":
            im.draft("RGB", (width, 1))
        rgb = im.convert("RGB")
        if rgb.size[0] > width:
            rgb.thumbnail((width, width * rgb.size[1] // rgb.size[0] + 1))
        out = io.BytesIO()
        rgb.save(out, "JPEG", quality=80)
        return out.getvalue()


def frame(rt: Runtime, episode: Episode, topic: str, t_s: float, width: int) -> Frame:
    tenth = round(t_s * 10)
    limits = Limits(rt.settings.max_chunk_bytes, rt.settings.max_record_bytes)
    with reading(rt.factory) as s:
        cached = s.scalar(
            select(FrameThumbnail).where(
                FrameThumbnail.episode_id == episode.id,
                FrameThumbnail.topic == topic,
                FrameThumbnail.tenth == tenth,
                FrameThumbnail.width == width,
            )
        )
    if cached is not None and rt.blobs.exists(cached.sha256):
        origin = _origin(rt, episode, limits)
        data = b"".join(rt.blobs.read_range(cached.sha256, 0, rt.blobs.size(cached.sha256)))
        return Frame(data, (cached.frame_ns - origin) / 1e9, cached.frame_ns)
    try:
        origin = _origin(rt, episode, limits)
        target = origin + int(tenth * 1e8)
        with rt.blobs.local_file(episode.sha256) as path:
            found = frame_near(path, limits, topic, target, WINDOW_NS)
    except DecodeError as exc:
        raise Unprocessable(f"episode {episode.id} cannot be decoded: {exc}") from None
    except NoFrame as exc:
        raise NotFound(f"episode {episode.id}: {topic!r}: {exc}") from None
    jpeg = _thumbnail(found.data, width)
    frame_ns = found.frame_ns
    sha = hashlib.sha256(jpeg).hexdigest()
    staged = rt.blobs.stage()
    try:
        staged.write(jpeg)
        staged.commit(sha)
    except BaseException:
        staged.abort()
        raise
    try:
        with transaction(rt.factory) as s:
            s.add(FrameThumbnail(episode_id=episode.id, topic=topic, tenth=tenth, width=width,
                                 frame_ns=frame_ns, sha256=sha))  # fmt: skip
    except IntegrityError:
        pass  # the same thumbnail was cached meanwhile, or the episode went
    return Frame(jpeg, (frame_ns - origin) / 1e9, frame_ns)
