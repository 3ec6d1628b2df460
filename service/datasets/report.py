"""The dataset report: a pure function of arrays gathered from the database.

It holds everything of the course's `dataset_report` (episodes, success rate, length mean ± std
[min, max], total transitions, per-dimension μ σ range utilisation, jerk mean/max and the count
above mean + 2σ) plus the metric table's thresholds as pass/warn, and the diversity index on a
bounded sample. Success rate is over known outcomes only, with its coverage beside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from service.scoring import metrics, moments

F64 = npt.NDArray[np.float64]

SUCCESS_MIN = 0.8
LENGTH_CV_MAX = 0.5
UTILISATION_MIN = 0.5
CLUSTER_MIN_SHARE = 0.05
SILHOUETTE_MIN = 0.5


@dataclass(frozen=True)
class ReportInput:
    dataset: str
    episodes: int  # all uploaded
    scored: int
    failed: int
    success_true: int
    success_known: int
    lengths: F64  # every scored episode
    jerks: F64  # per-step (the course's), baseline episodes
    moments: F64  # (episodes, 5d): encoded DimMoments (service/scoring/moments.py)
    fingerprints: F64  # (sample, f): a bounded uniform sample
    fingerprint_population: int
    action_low: list[float] | None
    action_high: list[float] | None
    flagged: int
    jerk_outliers: int = 0
    length_outliers: int = 0
    length_basis: str = "steps"  # Judgement.length_basis()
    small_task_episodes: int = 0  # Judgement.unjudged
    baseline: int = 0  # episodes the relative rules are computed over
    dim_names: list[str] = field(default_factory=list)
    jerks_per_s3: F64 = field(default_factory=lambda: np.empty(0))  # what jerk_outlier judges


def _f(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def success_rate(true: int, known: int) -> float | None:
    """Share of successes among episodes with a known outcome (missing is unknown, not true)."""
    return true / known if known else None


def finite_rows(rows: F64) -> F64:
    return rows[np.isfinite(rows).all(axis=1)] if rows.size else rows


def silhouette(dist: F64, labels: npt.NDArray[np.int64]) -> float:
    """Mean silhouette of a clustering, from the condensed distance vector."""
    from scipy.spatial.distance import squareform

    d = squareform(dist)
    n = d.shape[0]
    ks = np.unique(labels)
    if ks.size < 2 or ks.size >= n:
        return 0.0
    member = labels[:, None] == ks[None, :]  # (n, k)
    sums = d @ member.astype(np.float64)  # distance from each point to each cluster
    sizes = member.sum(axis=0).astype(np.float64)
    own = member.argmax(axis=1)
    own_size = sizes[own]
    with np.errstate(all="ignore"):
        a = sums[np.arange(n), own] / np.maximum(own_size - 1, 1)
        other = sums / sizes[None, :]
        other[np.arange(n), own] = np.inf
        b = other.min(axis=1)
        s = np.where(own_size > 1, (b - a) / np.maximum(a, b), 0.0)
    return float(np.nanmean(s))


def diversity(fingerprints: F64) -> dict[str, Any]:
    """Mean and std of pairwise distances, and clusters, on the (already bounded) sample.

    Rows holding NaN/Inf are left out (and `sample_size` says how many remained). Clusters:
    average-linkage hierarchy cut at half the mean pairwise distance, counting clusters of at
    least 5 % of the sample; the clustering only counts as structure when the mean silhouette
    of every sampled point reaches 0.5 (Kaufman & Rousseeuw: below that, structure is weak and
    could be artificial), so independent Gaussian noise reads as one cluster, not four. It
    tells apart distinct start/end configurations; it cannot tell whether the motions between
    them differ.
    """
    finite = finite_rows(fingerprints)
    n = int(finite.shape[0])
    out: dict[str, Any] = {
        "mean": None,
        "std": None,
        "clusters": None,
        "silhouette": None,
        "sample_size": n,
    }
    if n < 2:
        return out
    from scipy.cluster.hierarchy import fcluster, linkage
    from scipy.spatial.distance import pdist

    dist = pdist(finite)
    mean = float(dist.mean())
    out.update(mean=mean, std=float(dist.std()), clusters=1)
    if mean > 0 and n >= 4:
        labels = fcluster(linkage(dist, "average"), t=0.5 * mean, criterion="distance")
        sizes = np.bincount(labels)
        big = np.flatnonzero(sizes >= max(2, CLUSTER_MIN_SHARE * n))
        score = silhouette(dist, labels.astype(np.int64))  # every point, singletons count 0
        out["silhouette"] = score
        if big.size > 1 and score >= SILHOUETTE_MIN:
            out["clusters"] = int(big.size)
    return out


HISTOGRAM_BINS = 30


def histogram(values: F64, sigmas: float, bins: int = HISTOGRAM_BINS) -> dict[str, Any] | None:
    """Counts over equal-width bins, with the mean ± `sigmas`·σ lines the flags are drawn at.

    Length outliers are judged at 3σ, high jerk at 2σ (the course's report); the UI draws
    the lines where those rules cut.
    """
    v = values[np.isfinite(values)]
    if v.size == 0:
        return None
    with np.errstate(all="ignore"):  # absurd values: no σ lines, and no bins past overflow
        mean, std = float(v.mean()), float(v.std())
    lo, hi = float(v.min()), float(v.max())
    if hi == lo:
        lo, hi = lo - 0.5, hi + 0.5
    if not (math.isfinite(hi - lo) and math.isfinite(mean) and math.isfinite(std)):
        return None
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
    rate = success_rate(r.success_true, r.success_known)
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
    dims = moments.combine(r.moments)
    actions: list[dict[str, Any]] = []
    util_mean = None
    basis = "bounds" if r.action_low is not None else "course_formula"
    if dims is not None:
        lo, hi = dims.min, dims.max
        if r.action_low is not None and r.action_high is not None and len(r.action_low) == lo.size:
            util = metrics.utilisation_bounds(
                lo, hi, np.array(r.action_low), np.array(r.action_high)
            )
        else:
            basis = "course_formula"
            util = metrics.utilisation_course(lo, hi)
        finite_util = util[np.isfinite(util)]
        util_mean = float(finite_util.mean()) if finite_util.size else None
        dim_std = dims.std
        for i in range(lo.size):
            actions.append(
                {
                    "dim": i,
                    "name": r.dim_names[i] if i < len(r.dim_names) else f"[{i}]",
                    "mean": _f(dims.mean[i]),
                    "std": _f(dim_std[i]),
                    "min": _f(lo[i]),
                    "max": _f(hi[i]),
                    "utilisation": _f(util[i]),
                }
            )
    jerk: dict[str, Any] | None = None
    finite_jerks = jerks[np.isfinite(jerks)]
    if finite_jerks.size:
        jerk = {
            "mean": _f(float(finite_jerks.mean())),
            "max": _f(float(finite_jerks.max())),
            # The jerk_outlier rule's count (time-normalised jerk, baseline without the judged
            # episode), so the report and the flags agree.
            "above_mean_plus_2sigma": r.jerk_outliers,
        }
    div = diversity(r.fingerprints)
    div["population"] = r.fingerprint_population
    return {
        "dataset": r.dataset,
        "episodes": r.episodes,
        "scored": r.scored,
        "failed": r.failed,
        "flagged": r.flagged,
        "relative": {
            "baseline_episodes": r.baseline,
            "length_outliers": r.length_outliers,
            "length_judged_by": r.length_basis,
            "small_task_episodes": r.small_task_episodes,
            "jerk_outliers": r.jerk_outliers,
        },
        "success": {
            "rate": rate,
            "known": r.success_known,
            "coverage": r.success_known / r.episodes if r.episodes else None,
        },
        "length": length,
        "total_transitions": int(lengths.sum()) if lengths.size else 0,
        "actions": {
            "dims": len(actions),
            "utilisation_basis": basis,
            "episodes": int(r.moments.shape[0]),  # the baseline: absolute-rule failures out
            "per_dim": actions,
        },
        "jerk": jerk,
        "diversity": div,
        # The jerk histogram shows what the jerk_outlier rule judges: time-normalised jerk of
        # the baseline episodes, with its mean + 2σ line.
        "histograms": {
            "length": histogram(lengths, 3.0),
            "jerk": histogram(r.jerks_per_s3, 2.0),
        },
        "checks": {
            "success_rate": _check(
                None if rate is None else rate > SUCCESS_MIN,
                rate,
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
                "multiple clusters (silhouette ≥ 0.5) among start/end fingerprints",
            ),
        },
    }


def _num(x: float | None, places: int = 4) -> str:
    return "n/a" if x is None else f"{x:.{places}f}"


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
            f"  {d['name']}: μ={_num(d['mean'])} σ={_num(d['std'])} "
            f"range=[{_num(d['min'])}, {_num(d['max'])}] util={_pct(d['utilisation'])}"
        )
    if rep["jerk"]:
        j = rep["jerk"]
        lines += [
            "",
            "Smoothness (jerk):",
            f"  Mean: {_num(j['mean'], 6)}",
            f"  Max:  {_num(j['max'], 6)}",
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
