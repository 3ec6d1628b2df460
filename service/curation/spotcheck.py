"""Spot-check statistics: how curators' verdicts on a uniform sample compare with the flags.

Pure code. A verdict `drop` means the episode is bad; a flag claims it is. Over the reviewed
part of the sample: agreement = share where (flagged) == (dropped); precision = of the flagged,
the share dropped; recall = of the dropped, the share flagged. None where undefined.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any


def sample(ids: Sequence[str], fraction: float, seed: int) -> list[str]:
    import numpy as np

    if not ids:
        return []
    k = max(1, round(len(ids) * fraction))
    pick = np.random.default_rng([seed, 0x5C07]).choice(len(ids), min(k, len(ids)), replace=False)
    return [ids[i] for i in sorted(pick.tolist())]


def statistics(
    episode_ids: Sequence[str], flagged: set[str], verdicts: Mapping[str, str]
) -> dict[str, Any]:
    reviewed = [e for e in episode_ids if e in verdicts]
    tp = sum(1 for e in reviewed if e in flagged and verdicts[e] == "drop")
    fp = sum(1 for e in reviewed if e in flagged and verdicts[e] == "keep")
    fn = sum(1 for e in reviewed if e not in flagged and verdicts[e] == "drop")
    tn = len(reviewed) - tp - fp - fn
    return {
        "total": len(episode_ids),
        "reviewed": len(reviewed),
        "remaining": [e for e in episode_ids if e not in verdicts],
        "confusion": {
            "flagged_dropped": tp,
            "flagged_kept": fp,
            "unflagged_dropped": fn,
            "unflagged_kept": tn,
        },
        "agreement": (tp + tn) / len(reviewed) if reviewed else None,
        "flag_precision": tp / (tp + fp) if tp + fp else None,
        "flag_recall": tp / (tp + fn) if tp + fn else None,
    }
