"""Cross-embodiment comparison and normalisation statistics: pure functions over action samples.

Samples are each episode's `action_sample` (at most 32 evenly spaced rows), from a bounded
uniform sample of episodes, so distributions and quantiles are estimates and say their size.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from service.datasets.report import combine_dims

F64 = npt.NDArray[np.float64]

KS_WARN = 0.5
OVERLAP_WARN = 0.5


def normalisation(stats: F64, sample: F64) -> dict[str, Any]:
    """Per-dimension mean, std, min, max (exact) and q01, q99 (from the sample)."""
    dims = combine_dims(stats)
    if dims is None:
        return {"episodes": 0, "dims": 0, "per_dim": []}
    finite = sample[np.isfinite(sample).all(axis=1)] if sample.size else sample
    q = np.quantile(finite, [0.01, 0.99], axis=0) if finite.size else None
    per = []
    for i in range(dims["mean"].size):
        per.append(
            {
                "mean": float(dims["mean"][i]),
                "std": float(dims["std"][i]),
                "min": float(dims["min"][i]),
                "max": float(dims["max"][i]),
                "q01": None if q is None else float(q[0, i]),
                "q99": None if q is None else float(q[1, i]),
            }
        )
    return {
        "episodes": int(stats.shape[0]),
        "steps": int(dims["count"][0]),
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
        pooled = float(np.sqrt((x.var() + y.var()) / 2)) or 1e-12
        lo, hi = max(x.min(), y.min()), min(x.max(), y.max())
        union = max(x.max(), y.max()) - min(x.min(), y.min())
        overlap = float(max(0.0, hi - lo) / union) if union > 0 else 1.0
        per.append(
            {
                "dim": i,
                "wasserstein": float(wasserstein_distance(x, y)),
                "ks": float(ks_2samp(x, y).statistic),
                "mean_shift_sigma": float((y.mean() - x.mean()) / pooled),
                "std_ratio": float(y.std() / x.std()) if x.std() > 0 else None,
                "range_overlap": overlap,
            }
        )
    risky = [d["dim"] for d in per if d["ks"] > KS_WARN or d["range_overlap"] < OVERLAP_WARN]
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
