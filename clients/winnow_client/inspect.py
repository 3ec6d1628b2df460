"""What an MCAP file holds, and the dataset config that would score it: before mapping anything.

    winnow-client inspect episode.mcap          # offline, no server
    GET /episodes/{id}/inspect                  # the same report for a stored episode

Every topic with its schema, encodings, message count, rate and time span; for topics whose
messages decode, each numeric field (named by the same rules the server scores with,
`winnow_client.vectors`) with a sample value and the clock fields left out; every Metadata
record with its keys; and a suggested config — action and observation topics and fields,
camera topics, and where task, success, embodiment, robot id and operator live — with the
reason for each choice.
"""

from __future__ import annotations

import itertools
import json
import math
import re
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from winnow_client.dataset import decoder_factories
from winnow_client.models import EPISODE_FIELDS
from winnow_client.rosbag2 import CUSTOM_DATA_RECORD
from winnow_client.vectors import default_for, describe_rule, explain, select, time_ns

SAMPLE = 3  # messages decoded per topic for its fields
CLOCK_SAMPLE = 40  # first messages whose stamps are compared with their log times
STAMP = "header.stamp"
IMAGE_TYPES = ("CompressedImage", "Image", "RawImage", "CompressedVideo")
_ACTION = re.compile(r"action|command|cmd|target|teleop|control", re.I)
_STATE = re.compile(r"observation|state|joint_states|obs\b|proprio|feedback", re.I)
# Where recorders put labels, by key name (compared case-insensitively).
LABEL_KEYS: dict[str, tuple[str, ...]] = {
    "task": ("task", "task_name", "instruction", "language_instruction", "prompt", "language"),
    "success": ("success", "is_success", "succeeded", "outcome", "episode_success"),
    "embodiment": ("embodiment", "robot_type", "robot_model", "robot", "name"),
    "robot_id": ("robot_id", "robot_serial", "serial", "hostname"),
    "operator": ("operator", "user", "teleoperator"),
}


def _decoder(schema: Any, channel: Any, factories: list[Any]) -> Callable[[bytes], Any] | None:
    if channel.message_encoding == "json":
        return json.loads
    for factory in factories:
        try:
            dec = factory.decoder_for(channel.message_encoding, schema)
        except Exception:  # a schema the library cannot parse: reported, not fatal
            return None
        if dec is not None:
            return dec  # type: ignore[no-any-return]
    return None


def is_image(schema_name: str) -> bool:
    return schema_name.rsplit("/", 1)[-1].rsplit(".", 1)[-1] in IMAGE_TYPES


def inspect(path: str | Path) -> dict[str, Any]:
    """The report (a JSON-ready dict) for one MCAP file (one cut short: up to its cut)."""
    from winnow_client.dataset import messages, metadata

    topics: dict[int, dict[str, Any]] = {}
    times: dict[int, list[int]] = {}
    samples: dict[int, list[bytes]] = {}
    first: dict[int, list[tuple[int, bytes]]] = {}  # (log time, payload) of the first messages
    meta: list[dict[str, Any]] = []
    with open(path, "rb") as f:
        for schema, channel, message in messages(f):
            if channel.id not in topics:
                topics[channel.id] = {
                    "topic": channel.topic,
                    "schema": schema.name if schema is not None else "",
                    "schema_encoding": schema.encoding if schema is not None else "",
                    "message_encoding": channel.message_encoding,
                    "_schema": schema,
                    "_channel": channel,
                }
                times[channel.id] = []
                samples[channel.id] = []
                first[channel.id] = []
            times[channel.id].append(message.log_time)
            if not is_image(topics[channel.id]["schema"]):
                if len(samples[channel.id]) < SAMPLE:
                    samples[channel.id].append(bytes(message.data))
                if len(first[channel.id]) < CLOCK_SAMPLE:
                    first[channel.id].append((message.log_time, bytes(message.data)))
        for record in metadata(f):
            meta.append({"name": record.name, "metadata": dict(record.metadata)})
    factories = decoder_factories()
    out_topics = []
    for cid, info in sorted(topics.items(), key=lambda kv: kv[1]["topic"]):
        out_topics.append(_topic(info, sorted(times[cid]), samples[cid], factories, first[cid]))
    return {
        "topics": out_topics,
        "metadata": meta,
        "suggested": suggest(out_topics, meta),
    }


def inspect_bag(folder: Path, scratch: Path) -> dict[str, Any]:
    """The report for a rosbag2 bag folder, read as the uploader sends it: one episode."""
    from winnow_client.rosbag2 import read_bag, write_episode

    bag = read_bag(folder)
    path = bag.as_recorded
    if path is None:
        path = scratch / f"{folder.name}.mcap"
        write_episode(bag, path)
    report = inspect(path)
    report["bag"] = {
        "folder": str(folder),
        "files": [f.name for f in bag.files],
        "custom_data": bag.custom_data,
    }
    return report


def _topic(
    info: dict[str, Any],
    t: list[int],
    payloads: list[bytes],
    factories: list[Any],
    first: Sequence[tuple[int, bytes]] = (),
) -> dict[str, Any]:
    n = len(t)
    span = (t[-1] - t[0]) / 1e9 if n > 1 else 0.0
    out: dict[str, Any] = {
        "topic": info["topic"],
        "schema": info["schema"],
        "schema_encoding": info["schema_encoding"],
        "message_encoding": info["message_encoding"],
        "messages": n,
        "start_ns": t[0] if t else None,
        "duration_s": span,
        "rate_hz": (n - 1) / span if span > 0 else None,
        "image": is_image(info["schema"]),
        "rule": None,
        "fields": [],
        "skipped": [],
        "error": None,
        "bursts": None,  # where its stamps are steady and its log times come in bursts
    }
    if out["image"] or not payloads:
        return out
    decode = _decoder(info["_schema"], info["_channel"], factories)
    if decode is None:
        out["error"] = f"no decoder for {info['message_encoding']!r} / {info['schema_encoding']!r}"
        return out
    try:
        walk = explain(decode(payloads[0]), info["schema"])
    except Exception as exc:  # a topic that does not decode is reported, not fatal
        out["error"] = f"{type(exc).__name__}: {exc}"
        return out
    out["rule"] = describe_rule(info["schema"], None)
    out["fields"] = [
        {"name": name, "sample": value if math.isfinite(value) else None}
        for name, value in zip(walk.names or [], walk.values, strict=False)
    ]
    out["skipped"] = sorted(set(walk.skipped or []))
    out["bursts"] = _bursts(decode, first)
    return out


def _bursts(decode: Callable[[bytes], Any], first: Sequence[tuple[int, bytes]]) -> str | None:
    """The stamp field, where the first messages' header stamps are steady and their log
    times are not (a recorder that received them in the network's bursts): the clock a
    dataset should time them by."""
    if len(first) < 10:
        return None
    try:
        stamps = [time_ns(select(decode(payload), STAMP)) for _, payload in first]
    except Exception:  # no header stamp: nothing to suggest
        return None

    def spread(ts: list[int]) -> float:
        d = [b - a for a, b in itertools.pairwise(ts)]
        mean = sum(d) / len(d)
        if mean <= 0:
            return math.inf
        return math.sqrt(sum((x - mean) ** 2 for x in d) / len(d)) / mean

    logged = [t for t, _ in first]
    return STAMP if spread(logged) > 1.0 and spread(stamps) < 0.25 else None


def _pick(
    topics: list[dict[str, Any]], pattern: re.Pattern[str], exclude: Iterable[str] = ()
) -> dict[str, Any] | None:
    numeric = [t for t in topics if t["fields"] and t["topic"] not in set(exclude)]
    named = [t for t in numeric if pattern.search(t["topic"])]
    pool = named or []
    return max(pool, key=lambda t: (t["messages"], t["topic"]), default=None)


def suggest(topics: list[dict[str, Any]], meta: list[dict[str, Any]]) -> dict[str, Any]:
    """A dataset config for files like this one, with the reason for each choice."""
    reasons: list[str] = []
    by_name = {t["topic"]: t for t in topics}
    action = by_name.get("/action") if by_name.get("/action", {}).get("fields") else None
    if action is not None:
        reasons.append("action: /action is the convention's topic")
    else:
        action = _pick(topics, _ACTION)
        if action is not None:
            reasons.append(
                f"action: {action['topic']} is the busiest numeric topic named like a command"
            )
    state = None
    if by_name.get("/observation/state", {}).get("fields"):
        state = by_name["/observation/state"]
        reasons.append("observation: /observation/state is the convention's topic")
    else:
        state = _pick(topics, _STATE, exclude=[action["topic"]] if action else [])
        if state is not None:
            reasons.append(
                f"observation: {state['topic']} is the busiest numeric topic named like a state"
            )
    if action is None and state is not None:
        reasons.append("no topic looks like actions: map one, or only observations are scored")
    cameras = [t["topic"] for t in topics if t["image"]]
    if cameras:
        reasons.append(f"cameras: {', '.join(cameras)} carry image schemas")
    labels, label_reasons = _labels(meta)
    reasons += label_reasons
    reasons += _label_topics(topics, labels, meta)
    config: dict[str, Any] = {
        "action_topic": action["topic"] if action else "/action",
        "action_field": None,
        "observation_topic": state["topic"] if state else "/observation/state",
        "observation_field": None,
    }
    for role, t in (("action", action), ("observation", state)):
        if t is not None and t.get("bursts"):
            config[f"{role}_clock"] = t["bursts"]
            reasons.append(
                f"{role} clock: {t['bursts']} — {t['topic']}'s log times come in bursts (the "
                "recorder received its messages in the network's bursts?) while its stamps "
                "are steady"
            )
        if t is not None:
            d = default_for(t["schema"])
            rule = t["rule"] or ""
            what = "its well-known default" if d is not None else "every numeric field"
            reasons.append(f"{role} field: none — {what} ({rule}), {len(t['fields'])} dims")
    if labels:
        config["labels"] = labels
    return {"config": config, "camera_topics": cameras, "reasons": reasons}


def _labels(meta: list[dict[str, Any]]) -> tuple[dict[str, dict[str, str]], list[str]]:
    """Where each label lives when no `episode` record holds it (nor a bag's custom data,
    which the server reads for the convention's keys)."""
    episode: dict[str, str] = next((m["metadata"] for m in meta if m["name"] == "episode"), {})
    custom: dict[str, str] = next(
        (m["metadata"] for m in meta if m["name"] == CUSTOM_DATA_RECORD), {}
    )
    labels: dict[str, dict[str, str]] = {}
    reasons: list[str] = []
    for label in EPISODE_FIELDS:
        if label == "dataset" or label in episode or label in custom:
            if label in episode and label != "dataset":
                reasons.append(f"{label}: in the `episode` record, as the convention has it")
            elif label in custom and label != "dataset":
                reasons.append(f"{label}: in the bag's custom data ({custom[label]!r}), read as is")
            continue
        for record in meta:
            keys = {k.lower(): k for k in record["metadata"]}
            hit = next((keys[k] for k in LABEL_KEYS.get(label, ()) if k in keys), None)
            if hit is not None:
                labels[label] = {"record": record["name"], "key": hit}
                value = record["metadata"][hit]
                reasons.append(f"{label}: {record['name']}.{hit} = {value!r}")
                break
    return labels, reasons


# Message types a recorder publishes a label as (their one field is `data`).
_LABEL_SCHEMAS = {"task": ("String",), "success": ("Bool", "String")}


def _label_topics(
    topics: list[dict[str, Any]], labels: dict[str, dict[str, str]], meta: list[dict[str, Any]]
) -> list[str]:
    """A task or success no record holds, published on a topic named like it (a GUI's
    `/instruction` as std_msgs/String, a detector's `/episode/success` as std_msgs/Bool):
    mapped to the topic in `labels`; the reasons."""
    episode: dict[str, str] = next((m["metadata"] for m in meta if m["name"] == "episode"), {})
    reasons = []
    for label, kinds in _LABEL_SCHEMAS.items():
        if label in labels or label in episode:
            continue
        for t in topics:
            words = set(re.split(r"[/_\-.]+", t["topic"].lower()))
            kind = t["schema"].rsplit("/", 1)[-1]
            if (
                kind in kinds
                and t["schema"].startswith("std_msgs")
                and words & set(LABEL_KEYS[label])
            ):
                labels[label] = {"topic": t["topic"]}
                reasons.append(
                    f"{label}: {t['topic']} carries {t['schema']} messages — its last value"
                )
                break
    return reasons


def render(report: dict[str, Any]) -> str:
    """The report as a person reads it in a terminal."""
    lines = []
    if bag := report.get("bag"):
        n = len(bag["files"])
        lines.append(
            f"rosbag2 bag {bag['folder']}: {n} file{'s' if n > 1 else ''} "
            f"({', '.join(bag['files'])}), uploaded as one episode"
        )
    lines.append("Topics:")
    for t in report["topics"]:
        rate = f"{t['rate_hz']:.1f} Hz" if t["rate_hz"] else "—"
        lines.append(
            f"  {t['topic']}  {t['schema'] or '(no schema)'} [{t['message_encoding']}]  "
            f"{t['messages']} msgs, {rate}, {t['duration_s']:.2f} s"
        )
        if t["image"]:
            lines.append("      image topic (camera)")
        elif t["error"]:
            lines.append(f"      does not decode: {t['error']}")
        else:
            fields = ", ".join(
                f"{f['name']}={'NaN' if f['sample'] is None else format(f['sample'], '.4g')}"
                for f in t["fields"][:12]
            )
            more = f" … +{len(t['fields']) - 12}" if len(t["fields"]) > 12 else ""
            lines.append(f"      {len(t['fields'])} dims: {fields}{more}")
            if t["skipped"]:
                lines.append(f"      clock fields left out: {', '.join(t['skipped'])}")
    lines.append("Metadata records:")
    for m in report["metadata"] or [{"name": "(none)", "metadata": {}}]:
        lines.append(f"  {m['name']}: {', '.join(m['metadata']) or '—'}")
    s = report["suggested"]
    lines.append("Suggested dataset config (PUT /datasets/NAME/config):")
    lines.append("  " + json.dumps(s["config"], indent=2).replace("\n", "\n  "))
    if s["camera_topics"]:
        lines.append(f"  camera topics: {', '.join(s['camera_topics'])}")
    lines.append("Why:")
    lines += [f"  - {r}" for r in s["reasons"]]
    return "\n".join(lines) + "\n"
