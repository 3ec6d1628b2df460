"""Cheap signatures for near-duplicate episodes (the same demonstration recorded twice,
re-exported with other compression, replayed), pure numpy.

- Trajectory: the actions resampled to 32 points over the episode, each dimension
  standardised, hashed by 64 seeded random hyperplanes (SimHash): a replay with small noise or
  another rate differs in a few bits, another demonstration in about half of them. Beside it
  the levels standardising removed (each dimension's mean and spread): reaches of one scripted
  motion to different targets hash alike, and only the levels tell them apart.
- Frames: a difference hash (dHash, 64 bits) of the middle camera sample: recompression and
  resizing change a few bits.

Both are split into four 16-bit bands for the index (service/episodes/neardup.py): two
episodes whose signatures are close share a band with high probability, so candidates come
from four equality lookups, never a scan.
"""

from __future__ import annotations

import functools

import numpy as np
import numpy.typing as npt

from service.mcapio.decode import DecodedEpisode
from service.scoring.registry import Context, Scorer, ScoreResult

VERSION = "2"
POINTS = 32
NAME = "signature"  # the vector: 4 trajectory bands, 4 frame bands (-1 when none), steps,
# then the levels (each action dimension's mean, then its spread)


@functools.lru_cache(maxsize=64)
def _planes(seed: int, size: int) -> npt.NDArray[np.float64]:
    # The same hyperplanes for every episode of a width: drawn once per process.
    planes = np.random.default_rng([seed, size]).standard_normal((64, size))
    planes.flags.writeable = False
    return planes


_POWERS = np.uint64(1) << np.arange(64, dtype=np.uint64)


def _pack(bits: npt.NDArray[np.bool_]) -> int:
    return int(np.bitwise_or.reduce(np.where(bits, _POWERS[: bits.size], np.uint64(0))))


def simhash(x: npt.NDArray[np.float64], seed: int) -> int:
    return _pack((_planes(seed, x.size) @ x) > 0)


def trajectory_signature(
    actions: npt.NDArray[np.float64],
) -> tuple[int, npt.NDArray[np.float64]] | None:
    """The trajectory hash, and the levels it does not see: each dimension's mean and spread
    over the resampled steps (means first). The hash standardises every dimension, so only
    the motion's shape counts — scripted reaches to different targets share one; the levels
    tell them apart (service/episodes/neardup.py)."""
    a = np.asarray(actions, dtype=np.float64)
    # Absurd values (flagged out_of_range elsewhere) would overflow the moments: no signature.
    if a.ndim != 2 or a.shape[0] < 4 or not (np.abs(a) < 1e150).all():
        return None
    # Linear resampling of every dimension at once (np.interp per column, vectorised).
    at = np.linspace(0, a.shape[0] - 1, POINTS)
    lo = np.minimum(at.astype(np.int64), a.shape[0] - 2)
    frac = (at - lo)[:, None]
    r = a[lo] * (1 - frac) + a[lo + 1] * frac
    mean, spread = r.mean(axis=0), r.std(axis=0)
    z = (r - mean) / np.maximum(spread, 1e-9)
    if not np.isfinite(z).all():
        return None
    return simhash(z.ravel(), 0x51D), np.concatenate([mean, spread])


def dhash(gray: npt.NDArray[np.uint8]) -> int:
    g = np.asarray(gray, dtype=np.float64)
    h, w = g.shape[:2]
    ys = np.linspace(0, h, 9).astype(int)
    xs = np.linspace(0, w, 10).astype(int)
    cells = np.array(
        [[g[ys[i] : max(ys[i + 1], ys[i] + 1), xs[j] : max(xs[j + 1], xs[j] + 1)].mean()
          for j in range(9)] for i in range(8)]
    )  # fmt: skip
    return _pack((cells[:, 1:] > cells[:, :-1]).ravel())


def bands(value: int | None) -> list[float]:
    if value is None:
        return [-1.0] * 4
    return [float((value >> (16 * k)) & 0xFFFF) for k in range(4)]


def join(parts: list[float]) -> int | None:
    if any(p < 0 for p in parts):
        return None
    return sum(int(p) << (16 * k) for k, p in enumerate(parts))


def hamming(a: int, b: int) -> int:
    return (a ^ b).bit_count()


def _score(decoded: DecodedEpisode, ctx: Context) -> ScoreResult:
    action = decoded.streams.get("action")
    found = trajectory_signature(action.values) if action is not None and len(action) else None
    frame = None
    for _topic, cam in sorted(decoded.cameras.items()):
        if cam.gray and not cam.depth:  # a picture's hash; a depth map has none
            frame = dhash(cam.gray[len(cam.gray) // 2])
            break
    if found is None:
        return ScoreResult()
    traj, levels = found
    steps = float(len(action or ()))
    return ScoreResult(vectors={NAME: [*bands(traj), *bands(frame), steps, *levels.tolist()]})


SIGNATURE = Scorer("signature", VERSION, _score)
