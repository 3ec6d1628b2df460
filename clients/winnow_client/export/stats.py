"""Normalisation statistics of exported features, with Winnow's definitions (the manifest's
`normalization`): per dimension min, max, mean, population std, count, and the 1st and 99th
percentiles; for cameras per channel on [0, 1] pixels, shaped (C, 1, 1) as LeRobot keeps them."""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

IMAGES_PER_EPISODE = 48  # frames decoded per camera and episode for its statistics


def vector_stats(values: npt.ArrayLike) -> dict[str, Any]:
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 1:
        v = v[:, None]
    return {
        "min": v.min(axis=0).tolist(),
        "max": v.max(axis=0).tolist(),
        "mean": v.mean(axis=0).tolist(),
        "std": v.std(axis=0).tolist(),
        "count": [int(v.shape[0])],
        "q01": np.quantile(v, 0.01, axis=0).tolist(),
        "q99": np.quantile(v, 0.99, axis=0).tolist(),
    }


def decode_image(data: bytes, *, reduce_to: int | None = None) -> npt.NDArray[np.uint8]:
    """(H, W, 3) uint8 pixels; `reduce_to` lets JPEG decode at a fraction of its size."""
    from PIL import Image

    with Image.open(io.BytesIO(data)) as im:
        if reduce_to is not None and im.format == "JPEG":
            im.draft("RGB", (reduce_to, reduce_to))
        return np.asarray(im.convert("RGB"), dtype=np.uint8)


def sample(frames: Sequence[bytes], k: int = IMAGES_PER_EPISODE) -> list[bytes]:
    if len(frames) <= k:
        return list(frames)
    at = np.linspace(0, len(frames) - 1, k).round().astype(int)
    return [frames[i] for i in at.tolist()]


def image_stats(frames: Sequence[bytes]) -> dict[str, Any]:
    """Per-channel statistics of a sample of frames (decoded at reduced size: the moments of
    a downscaled image are those of the full one to well under 1 %)."""
    pixels = (
        np.concatenate(
            [decode_image(f, reduce_to=160).reshape(-1, 3) for f in sample(frames)]
        ).astype(np.float64)
        / 255.0
    )

    def shaped(x: npt.NDArray[np.float64]) -> list[list[list[float]]]:
        return [[[float(c)]] for c in x.tolist()]

    return {
        "min": shaped(pixels.min(axis=0)),
        "max": shaped(pixels.max(axis=0)),
        "mean": shaped(pixels.mean(axis=0)),
        "std": shaped(pixels.std(axis=0)),
        "count": [len(frames)],
    }


def merge(parts: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Pooled statistics of several episodes' (exact for min, max, mean, std, count; the
    percentiles are the count-weighted mean of the parts', as LeRobot aggregates them)."""
    counts = np.array([p["count"][0] for p in parts], dtype=np.float64)
    total = counts.sum()
    w = counts / total
    out: dict[str, Any] = {}
    shape = np.asarray(parts[0]["mean"]).shape
    means = np.stack([np.asarray(p["mean"], dtype=np.float64) for p in parts])
    stds = np.stack([np.asarray(p["std"], dtype=np.float64) for p in parts])
    wb = w.reshape((-1,) + (1,) * len(shape))
    mean = (wb * means).sum(axis=0)
    var = (wb * (stds**2 + (means - mean) ** 2)).sum(axis=0)
    out["min"] = np.min(np.stack([np.asarray(p["min"]) for p in parts]), axis=0).tolist()
    out["max"] = np.max(np.stack([np.asarray(p["max"]) for p in parts]), axis=0).tolist()
    out["mean"] = mean.tolist()
    out["std"] = np.sqrt(np.maximum(var, 0.0)).tolist()
    out["count"] = [int(total)]
    for q in ("q01", "q99"):
        if all(q in p for p in parts):
            vals = np.stack([np.asarray(p[q], dtype=np.float64) for p in parts])
            out[q] = (wb * vals).sum(axis=0).tolist()
    return out
