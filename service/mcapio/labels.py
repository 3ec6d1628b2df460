"""Labels a recorder publishes on a topic instead of writing a Metadata record: a language
instruction on `/instruction` (std_msgs/String), a success detector's std_msgs/Bool at the end
of the episode. A label's value is what the topic's last message holding one says; which
message and which field are kept with the value, so the episode can say where it came from.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from service.mcapio.values import fields_of, select

MAX_TRIED = 200  # messages read back from the last before a topic is said to hold no value
# As long as the same label may be when given with an upload.
MAX_CHARS = {"task": 10_000}
MAX_NAME_CHARS = 200


@dataclass(frozen=True)
class LabelTopic:
    topic: str
    field: str | None = None  # None: `data` (std_msgs wrappers), or the message's only field


@dataclass(frozen=True)
class TopicLabel:
    value: str | None  # None: no message holds one (`note` says why)
    source: str  # "topic:/instruction.data": where the value was read
    note: str | None = None


def text_of(value: Any) -> str | None:
    """A label's text from a message's field: booleans as true/false (so success parses),
    numbers as written, strings stripped; None for anything else or nothing."""
    if isinstance(value, bool | np.bool_):
        return "true" if value else "false"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        return repr(float(value)) if math.isfinite(value) else None
    if isinstance(value, bytes | bytearray):
        try:
            value = bytes(value).decode("utf-8")
        except UnicodeDecodeError:
            return None
    if isinstance(value, str):
        return value.strip() or None
    return None


def _field(message: Any, wanted: str | None) -> tuple[str, Any]:
    if wanted is not None:
        return wanted, select(message, wanted)
    fields = fields_of(message) or []
    names = [name for name, _ in fields]
    if "data" in names:
        return "data", dict(fields)["data"]
    if len(fields) == 1:
        return fields[0]
    raise KeyError(f"the message has {len(fields)} fields ({', '.join(names[:8])}): set `field`")


def read_label(
    label: str, ref: LabelTopic, messages: Sequence[tuple[int, bytes, Callable[[bytes], Any]]]
) -> TopicLabel:
    """The label from (log time, payload, its channel's decoder) of the topic's messages, read
    from the last back."""
    source = f"topic:{ref.topic}" + (f".{ref.field}" if ref.field else "")
    if not messages:
        return TopicLabel(None, source, f"{label}: no message on {ref.topic}")
    ordered = sorted(range(len(messages)), key=lambda i: messages[i][0])
    limit = MAX_CHARS.get(label, MAX_NAME_CHARS)
    for i in reversed(ordered[-MAX_TRIED:]):
        try:
            _, payload, decode = messages[i]
            name, value = _field(decode(payload), ref.field)
        except (KeyError, IndexError, TypeError) as exc:
            why = exc.args[0] if exc.args else type(exc).__name__
            return TopicLabel(None, source, f"{label} from {ref.topic}: {why}")
        except Exception as exc:  # a decoder's own error, whatever the library
            return TopicLabel(
                None, source, f"{label} from {ref.topic}: a message does not decode ({exc})"
            )
        text = text_of(value)
        if text is None:
            continue
        where = f"topic:{ref.topic}.{name}"
        if len(text) > limit:
            return TopicLabel(None, where, f"{label} from {ref.topic} is over {limit} characters")
        return TopicLabel(text, where)
    what = f"field {ref.field!r}" if ref.field else "its data"
    return TopicLabel(None, source, f"{label}: no message on {ref.topic} holds a value in {what}")
