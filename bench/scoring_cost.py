"""Scoring cost per episode, next to decoding cost and the course's per-episode loop.

On the standard episode (1,500 steps at 50 Hz, 7-dim action, 14-dim state, zstd), per encoding:
- decode: Winnow's adapter (fast paths on) from the stored file to arrays;
- score: the `core` scorer (every metric and scoring-time flag) on those arrays;
- course: a faithful reimplementation of the course's per-episode work on the same arrays —
  `DataQualityPipeline._check_episode` (length, success, NaN/Inf, jerk threshold) plus the
  per-episode parts of `dataset_report` (jerk, per-dimension stats and utilisation), with its
  Python-list handling (`np.array(episode["actions"])` from lists, as the course stores them).

    .venv/bin/python bench/scoring_cost.py [--repeat 20]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from ingest_rate import standard_episode  # noqa: E402

from service.mcapio.decode import TopicMapping, decode_episode  # noqa: E402
from service.mcapio.reader import Limits  # noqa: E402
from service.scoring.core import score  # noqa: E402
from service.scoring.policy import Policy  # noqa: E402
from service.scoring.registry import Context  # noqa: E402

MAPPING = {"action": TopicMapping("/action"), "observation": TopicMapping("/observation/state")}


def course_episode(
    episode: dict, min_length=10, max_length=1000, success_only=False, jerk_threshold=0.5
) -> tuple[str | None, dict]:  # type: ignore[type-arg]
    """The course's per-episode checks and report arithmetic, as written there."""

    def compute_smoothness(actions: np.ndarray) -> float:
        if len(actions) < 4:
            return 0.0
        velocity = np.diff(actions, axis=0)
        acceleration = np.diff(velocity, axis=0)
        jerk = np.diff(acceleration, axis=0)
        return float(np.mean(np.abs(jerk)))

    reason = None
    length = len(episode["actions"])
    if length < min_length:
        reason = f"too_short ({length})"
    elif length > max_length:
        reason = f"too_long ({length})"
    elif success_only and not episode.get("metadata", {}).get("success", True):
        reason = "failed_episode"
    else:
        actions = np.array(episode["actions"])
        if np.any(np.isnan(actions)) or np.any(np.isinf(actions)):
            reason = "nan_or_inf"
        elif jerk_threshold is not None and compute_smoothness(actions) > jerk_threshold:
            reason = "high_jerk"
    actions = np.array(episode["actions"])
    stats = {"jerk": compute_smoothness(actions)}
    for d in range(actions.shape[1]):
        col = actions[:, d]
        util = (col.max() - col.min()) / (2 * max(abs(col.max()), abs(col.min())) + 1e-8)
        stats[f"dim{d}"] = (col.mean(), col.std(), col.min(), col.max(), util)
    obs = np.array(episode["observations"])
    stats["fingerprint"] = np.concatenate([obs[0], obs[-1]])
    return reason, stats


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args()
    ctx = Context("bench", "pick up the block", True, Policy())
    limits = Limits(256 << 20, 512 << 20)
    print(
        f"{'encoding':10} {'decode':>10} {'score':>10} {'course loop':>12} "
        f"{'score/decode':>13} {'score/course':>13}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for encoding in ("json", "ros2", "protobuf", "ros1"):
            path = Path(tmp) / f"{encoding}.mcap"
            path.write_bytes(standard_episode(encoding, 0))
            decoded = decode_episode(path, MAPPING, limits)
            t0 = time.perf_counter()
            for _ in range(args.repeat):
                decoded = decode_episode(path, MAPPING, limits)
            t_decode = (time.perf_counter() - t0) / args.repeat
            t0 = time.perf_counter()
            for _ in range(args.repeat):
                score(decoded, ctx)
            t_score = (time.perf_counter() - t0) / args.repeat
            episode = {
                "actions": decoded.streams["action"].values.tolist(),
                "observations": decoded.streams["observation"].values.tolist(),
                "metadata": {"success": True},
            }
            t0 = time.perf_counter()
            for _ in range(args.repeat):
                course_episode(episode)
            t_course = (time.perf_counter() - t0) / args.repeat
            print(
                f"{encoding:10} {t_decode * 1e3:8.2f}ms {t_score * 1e3:8.2f}ms "
                f"{t_course * 1e3:10.2f}ms {t_score / t_decode:12.2f}x {t_score / t_course:12.2f}x"
            )
    print(
        "\nscore: all ~45 metrics, 9 flag rules, fingerprint, per-dim stats, action sample; "
        "course loop: its 4 checks plus report arithmetic"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
