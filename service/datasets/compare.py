"""Cross-embodiment comparison and normalisation statistics: pure functions over action samples.

Samples are each episode's `action_sample` (at most 32 evenly spaced rows), from a bounded
uniform sample of episodes, so distributions and quantiles are estimates and say their size.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from service.scoring import moments

F64 = npt.NDArray[np.float64]

KS_WARN = 0.5
OVERLAP_WARN = 0.5


def _f(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def normalisation(stats: F64, sample: F64, names: Sequence[str] = ()) -> dict[str, Any]:
    """Per-dimension mean, std, min, max (exact, from encoded moments) and q01, q99 (from the
    sample), each dimension with its name. Non-finite values are null, never NaN."""
    dims = moments.combine(stats)
    if dims is None:
        return {"episodes": 0, "dims": 0, "per_dim": []}
    d = dims.dims
    finite = sample[np.isfinite(sample).all(axis=1)] if sample.size else sample
    q = np.quantile(finite, [0.01, 0.99], axis=0) if finite.size and finite.shape[1] == d else None
    std = dims.std
    per = []
    for i in range(d):
        per.append(
            {
                "name": names[i] if i < len(names) else f"[{i}]",
                "mean": _f(dims.mean[i]),
                "std": _f(std[i]),
                "min": _f(dims.min[i]),
                "max": _f(dims.max[i]),
                "q01": None if q is None else _f(q[0, i]),
                "q99": None if q is None else _f(q[1, i]),
            }
        )
    return {
        "episodes": int(stats.shape[0]),
        "steps": int(dims.count.max()) if d else 0,
        "quantile_sample_rows": int(finite.shape[0]) if finite.size else 0,
        "dims": len(per),
        "per_dim": per,
    }


def compare(a: F64, b: F64, name_a: str, name_b: str) -> dict[str, Any]:
    """Per-dimension distribution distances between two datasets' action samples."""
    from scipy.stats import ks_2samp, wasserstein_distance

    da, db = a.shape[1] if a.ndim == 2 else 0, b.shape[1] if b.ndim == 2 else 0
    shared = min(da, db)
    a = a[np.isfinite(a).all(axis=1)] if a.size else a
    b = b[np.isfinite(b).all(axis=1)] if b.size else b
    per: list[dict[str, Any]] = []
    warnings: list[str] = []
    if da != db:
        warnings.append(
            f"{name_a} has {da} action dimensions and {name_b} has {db}: only the first "
            f"{shared} can be compared, and a shared policy head would mix unrelated controls"
        )
    if a.shape[0] == 0 or b.shape[0] == 0:
        warnings.append("one of the datasets has no scored actions to compare")
        shared = 0
    for i in range(shared):
        x, y = a[:, i], b[:, i]
        with np.errstate(all="ignore"):  # absurd values overflow: reported as null
            pooled = float(np.sqrt((x.var() + y.var()) / 2)) or 1e-12
            lo, hi = max(x.min(), y.min()), min(x.max(), y.max())
            union = max(x.max(), y.max()) - min(x.min(), y.min())
            overlap = float(max(0.0, hi - lo) / union) if union > 0 else 1.0
            per.append(
                {
                    "dim": i,
                    "wasserstein": _f(float(wasserstein_distance(x, y))),
                    "ks": float(ks_2samp(x, y).statistic),
                    "mean_shift_sigma": _f(float((y.mean() - x.mean()) / pooled)),
                    "std_ratio": _f(float(y.std() / x.std())) if x.std() > 0 else None,
                    "range_overlap": _f(overlap),
                }
            )
    risky = [
        d["dim"] for d in per if d["ks"] > KS_WARN or (d["range_overlap"] or 0.0) < OVERLAP_WARN
    ]
    if risky:
        warnings.append(
            f"dimensions {risky} barely overlap (KS > {KS_WARN} or range overlap < "
            f"{OVERLAP_WARN:.0%}): the same action value means different motions here, so "
            "co-training without per-dataset normalisation risks negative transfer"
        )
    return {
        "a": name_a,
        "b": name_b,
        "dims": {"a": da, "b": db, "compared": shared},
        "sample_rows": {"a": int(a.shape[0]), "b": int(b.shape[0])},
        "per_dim": per,
        "negative_transfer_risk": bool(warnings),
        "warnings": warnings,
    }
