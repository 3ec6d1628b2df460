"""Augmentations from the course's table 86.4 that apply to logged data. Pure numpy, seeded by
the `rng` you pass (`numpy.random.default_rng(seed)`), shapes kept unless stated.

Not here: camera-pose perturbation. It needs the scene's 3-D structure (depth and camera
intrinsics/extrinsics) to re-render a view, which robot logs rarely carry; faking it with a 2-D
warp would teach the policy wrong geometry.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]


def action_noise(actions: F64, scale: float, rng: np.random.Generator) -> F64:
    """Add Gaussian noise with std `scale` × each dimension's own std over the episode.

    Shape kept; the per-dimension mean is unchanged in expectation and the variance grows by
    a factor (1 + scale²). Dimensions that never move get no noise.
    """
    a = np.asarray(actions, dtype=np.float64)
    std = np.nanstd(a, axis=0, keepdims=True) if a.size else np.zeros((1, a.shape[-1]))
    return a + rng.normal(0.0, 1.0, a.shape) * scale * std


def temporal_subsample(
    times_ns: npt.NDArray[np.int64], values: F64, factor: int, rng: np.random.Generator
) -> tuple[npt.NDArray[np.int64], F64]:
    """Keep every `factor`-th step from a random phase: the same motion at 1/factor the rate.

    Returns (times, values) with ceil((n - phase) / factor) rows; timestamps are kept, so time
    derivatives stay in real units.
    """
    if factor < 1:
        raise ValueError("factor must be at least 1")
    phase = int(rng.integers(0, factor)) if len(values) > factor else 0
    return times_ns[phase::factor], values[phase::factor]


def color_jitter(
    image: U8,
    rng: np.random.Generator,
    brightness: float = 0.2,
    contrast: float = 0.2,
    saturation: float = 0.2,
) -> U8:
    """Scale brightness, contrast and saturation of an (H, W, 3) uint8 image by factors drawn
    uniformly from [1 - x, 1 + x]. Shape and dtype kept; values clipped to 0..255."""
    img = np.asarray(image, dtype=np.float64)
    img = img * rng.uniform(1 - brightness, 1 + brightness)
    mean = img.mean()
    img = (img - mean) * rng.uniform(1 - contrast, 1 + contrast) + mean
    if img.ndim == 3 and img.shape[2] == 3:
        gray = img @ np.array([0.299, 0.587, 0.114])
        img = (img - gray[..., None]) * rng.uniform(1 - saturation, 1 + saturation) + gray[
            ..., None
        ]
    out: U8 = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return out


def random_crop(image: U8, size: tuple[int, int], rng: np.random.Generator) -> U8:
    """An (h, w) window at a uniformly random position; shape becomes (h, w, C). Resize it
    back with your image library if the policy needs the original size."""
    h, w = size
    if h > image.shape[0] or w > image.shape[1]:
        raise ValueError(f"crop {size} is larger than the image {image.shape[:2]}")
    top = int(rng.integers(0, image.shape[0] - h + 1))
    left = int(rng.integers(0, image.shape[1] - w + 1))
    window: U8 = image[top : top + h, left : left + w]
    return window


def relabel_goal(task: str, aliases: Mapping[str, Sequence[str]], rng: np.random.Generator) -> str:
    """Goal relabeling through a task-alias map: the instruction, or one of its aliases, drawn
    uniformly. Tasks without aliases come back unchanged."""
    options = [task, *aliases.get(task, ())]
    return options[int(rng.integers(0, len(options)))]
