"""The dataset report: a pure function of arrays gathered from the database.

It holds everything of the course's `dataset_report` (episodes, success rate, length mean ± std
[min, max], total transitions, per-dimension μ σ range utilisation, jerk mean/max and the count
above mean + 2σ) plus the metric table's thresholds as pass/warn, and the diversity index on a
bounded sample. Success rate is over known outcomes only, with its coverage beside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]

SUCCESS_MIN = 0.8
LENGTH_CV_MAX = 0.5
UTILISATION_MIN = 0.5
CLUSTER_MIN_SHARE = 0.05


@dataclass(frozen=True)
class ReportInput:
    dataset: str
    episodes: int  # all uploaded
    scored: int
    failed: int
    success_true: int
    success_known: int
    lengths: F64
    jerks: F64
    action_stats: F64  # (episodes, 1 + 4d): count, sum, sumsq, min, max
    fingerprints: F64  # (sample, f): a bounded uniform sample
    fingerprint_population: int
    action_low: list[float] | None
    action_high: list[float] | None
    flagged: int


def _f(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def combine_dims(stats: F64) -> dict[str, F64] | None:
    """Exact dataset per-dimension mean/std/min/max from per-episode sums."""
    if stats.size == 0:
        return None
    d = (stats.shape[1] - 1) // 4
    count = stats[:, 0].sum()
    if count == 0:
        return None
    total = np.nansum(stats[:, 1 : 1 + d], axis=0)
    total_sq = np.nansum(stats[:, 1 + d : 1 + 2 * d], axis=0)
    mean = total / count
    std = np.sqrt(np.maximum(total_sq / count - mean * mean, 0.0))
    return {
        "count": np.array([count]),
        "mean": mean,
        "std": std,
        "min": np.nanmin(stats[:, 1 + 2 * d : 1 + 3 * d], axis=0),
        "max": np.nanmax(stats[:, 1 + 3 * d : 1 + 4 * d], axis=0),
    }


def diversity(fingerprints: F64) -> dict[str, Any]:
    """Mean and std of pairwise distances, and clusters, on the (already bounded) sample.

    Clusters: average-linkage hierarchy cut at half the mean pairwise distance; a cluster
    counts when it holds at least 5 % of the sample.
    """
    n = fingerprints.shape[0]
    if n < 2:
        return {"mean": None, "std": None, "clusters": None, "sample_size": n}
    from scipy.cluster.hierarchy import fcluster, linkage
    from scipy.spatial.distance import pdist

    finite = fingerprints[np.isfinite(fingerprints).all(axis=1)]
    if finite.shape[0] < 2:
        return {"mean": None, "std": None, "clusters": None, "sample_size": int(finite.shape[0])}
    dist = pdist(finite)
    mean = float(dist.mean())
    clusters = 1
    if mean > 0:
        labels = fcluster(linkage(dist, "average"), t=0.5 * mean, criterion="distance")
        sizes = np.bincount(labels)
        clusters = int(np.count_nonzero(sizes >= max(2, CLUSTER_MIN_SHARE * finite.shape[0])))
    return {
        "mean": mean,
        "std": float(dist.std()),
        "clusters": max(1, clusters),
        "sample_size": int(finite.shape[0]),
    }


HISTOGRAM_BINS = 30


def histogram(values: F64, sigmas: float, bins: int = HISTOGRAM_BINS) -> dict[str, Any] | None:
    """Counts over equal-width bins, with the mean ± `sigmas`·σ lines the flags are drawn at.

    Length outliers are judged at 3σ, high jerk at 2σ (the course's report); the UI draws
    the lines where those rules cut.
    """
    v = values[np.isfinite(values)]
    if v.size == 0:
        return None
    mean, std = float(v.mean()), float(v.std())
    lo, hi = float(v.min()), float(v.max())
    if hi == lo:
        lo, hi = lo - 0.5, hi + 0.5
    counts, edges = np.histogram(v, bins=bins, range=(lo, hi))
    return {
        "edges": [float(e) for e in edges],
        "counts": [int(c) for c in counts],
        "mean": mean,
        "std": std,
        "sigmas": sigmas,
        "lower": mean - sigmas * std,
        "upper": mean + sigmas * std,
    }


def _check(ok: bool | None, value: float | None, rule: str) -> dict[str, Any]:
    status = "unknown" if ok is None else ("pass" if ok else "warn")
    return {"status": status, "value": value, "rule": rule}


def build_report(r: ReportInput) -> dict[str, Any]:
    lengths, jerks = r.lengths, r.jerks
    success_rate = r.success_true / r.success_known if r.success_known else None
    length = None
    cv = None
    if lengths.size:
        mean, std = float(lengths.mean()), float(lengths.std())
        cv = std / mean if mean > 0 else None
        length = {
            "mean": mean,
            "std": std,
            "min": float(lengths.min()),
            "max": float(lengths.max()),
            "cv": cv,
        }
    dims = combine_dims(r.action_stats)
    actions: list[dict[str, Any]] = []
    util_mean = None
    basis = "bounds" if r.action_low is not None else "course_formula"
    if dims is not None:
        lo, hi = dims["min"], dims["max"]
        if r.action_low is not None and r.action_high is not None and len(r.action_low) == lo.size:
            low, high = np.array(r.action_low), np.array(r.action_high)
            util = np.clip((np.minimum(hi, high) - np.maximum(lo, low)) / (high - low), 0, 1)
        else:
            basis = "course_formula"
            util = (hi - lo) / (2 * np.maximum(np.abs(hi), np.abs(lo)) + 1e-8)
        util_mean = float(np.nanmean(util))
        for i in range(lo.size):
            actions.append(
                {
                    "dim": i,
                    "mean": _f(dims["mean"][i]),
                    "std": _f(dims["std"][i]),
                    "min": _f(lo[i]),
                    "max": _f(hi[i]),
                    "utilisation": _f(util[i]),
                }
            )
    jerk: dict[str, Any] | None = None
    if jerks.size:
        jm, js = float(jerks.mean()), float(jerks.std())
        jerk = {
            "mean": jm,
            "max": float(jerks.max()),
            "above_mean_plus_2sigma": int(np.count_nonzero(jerks > jm + 2 * js)),
        }
    div = diversity(r.fingerprints)
    div["population"] = r.fingerprint_population
    return {
        "dataset": r.dataset,
        "episodes": r.episodes,
        "scored": r.scored,
        "failed": r.failed,
        "flagged": r.flagged,
        "success": {
            "rate": success_rate,
            "known": r.success_known,
            "coverage": r.success_known / r.episodes if r.episodes else None,
        },
        "length": length,
        "total_transitions": int(lengths.sum()) if lengths.size else 0,
        "actions": {"dims": len(actions), "utilisation_basis": basis, "per_dim": actions},
        "jerk": jerk,
        "diversity": div,
        "histograms": {"length": histogram(lengths, 3.0), "jerk": histogram(jerks, 2.0)},
        "checks": {
            "success_rate": _check(
                None if success_rate is None else success_rate > SUCCESS_MIN,
                success_rate,
                "> 80 % of demos succeed",
            ),
            "length_cv": _check(None if cv is None else cv < LENGTH_CV_MAX, cv, "CV < 0.5"),
            "range_utilisation": _check(
                None if util_mean is None else util_mean > UTILISATION_MIN,
                util_mean,
                "> 50 % of range used",
            ),
            "diversity": _check(
                None if div["clusters"] is None else div["clusters"] > 1,
                div["clusters"],
                "multiple clusters",
            ),
        },
    }


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.1%}"


def render_text(rep: dict[str, Any]) -> str:
    """The report laid out the way the course's `dataset_report` prints it."""
    bar = "=" * 60
    lines = [bar, f"DATASET QUALITY REPORT: {rep['dataset']}", bar, "", "Basic Stats:"]
    s = rep["success"]
    lines.append(
        f"  Episodes: {rep['episodes']} ({rep['scored']} scored, {rep['failed']} failed, "
        f"{rep['flagged']} flagged)"
    )
    lines.append(
        f"  Success rate: {_pct(s['rate'])} of {s['known']} known (coverage {_pct(s['coverage'])})"
    )
    if rep["length"]:
        ln = rep["length"]
        lines.append(
            f"  Length: {ln['mean']:.0f} ± {ln['std']:.0f} [{ln['min']:.0f}, {ln['max']:.0f}]"
        )
    lines.append(f"  Total transitions: {rep['total_transitions']:,}")
    a = rep["actions"]
    lines += [
        "",
        f"Action Statistics ({a['dims']} dimensions, utilisation: {a['utilisation_basis']}):",
    ]
    for d in a["per_dim"]:
        lines.append(
            f"  dim {d['dim']}: μ={d['mean']:.4f} σ={d['std']:.4f} "
            f"range=[{d['min']:.4f}, {d['max']:.4f}] util={_pct(d['utilisation'])}"
        )
    if rep["jerk"]:
        j = rep["jerk"]
        lines += [
            "",
            "Smoothness (jerk):",
            f"  Mean: {j['mean']:.6f}",
            f"  Max:  {j['max']:.6f}",
            f"  Episodes with high jerk (>2σ): {j['above_mean_plus_2sigma']}",
        ]
    dv = rep["diversity"]
    if dv["mean"] is not None:
        lines += [
            "",
            f"Diversity (sample of {dv['sample_size']} of {dv['population']}):",
            f"  Pairwise distance: {dv['mean']:.4f} ± {dv['std']:.4f}",
            f"  Clusters: {dv['clusters']}",
        ]
    lines += ["", "Checks:"]
    for name, c in rep["checks"].items():
        lines.append(f"  {name:18} {c['status']:7} ({c['rule']})")
    lines.append(bar)
    return "\n".join(lines) + "\n"
