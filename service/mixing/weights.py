"""Dataset weights for the mixing strategies: pure numpy over per-dataset sizes.

Temperature follows the formula, `p_i ∝ n_i^(1/T)`, computed in log space as
`softmax(log(n_i) / T)` so it never overflows: T = 1 is proportional, T > 1 flattens toward
uniform, T < 1 concentrates on the largest datasets, T → 0 is the largest only, T = inf is
uniform. `alpha` is the exponent itself (alpha = 1/T). Datasets with no eligible episode get 0.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]


def exponent_weights(sizes: F64, exponent: float) -> F64:
    """p ∝ n^exponent over the datasets with n > 0, in log space."""
    n = np.asarray(sizes, dtype=np.float64)
    live = n > 0
    p = np.zeros_like(n)
    if not live.any():
        return p
    if math.isinf(exponent):
        # T → 0: all weight on the largest (ties share it).
        top = n == n[live].max()
        p[top] = 1.0 / top.sum()
        return p
    # Relative to the dataset that gets the most weight, so a huge exponent (a tiny T) gives
    # 0 · ∞ nowhere: the others' logits go to −∞ and their weights to 0, the T → 0 limit.
    logs = np.log(n[live])
    ref = logs.max() if exponent > 0 else logs.min()
    with np.errstate(over="ignore"):
        logits = exponent * (logs - ref)
    w = np.exp(logits)
    p[live] = w / w.sum()
    return p


def temperature_weights(sizes: F64, temperature: float) -> F64:
    if temperature < 0 or math.isnan(temperature):
        raise ValueError("temperature must be >= 0 (inf for uniform)")
    exponent = math.inf if temperature == 0 else 1.0 / temperature  # 1/inf == 0: uniform
    return exponent_weights(sizes, exponent)


def uniform_weights(sizes: F64) -> F64:
    return exponent_weights(sizes, 0.0)


def proportional_weights(sizes: F64) -> F64:
    return exponent_weights(sizes, 1.0)


def task_cell_weights(tasks: list[str], sizes: list[float]) -> F64:
    """Weights of (dataset, task) cells: equal per task, a task's weight split over the cells
    that hold it by their eligible episodes. `tasks[j]` and `sizes[j]` describe cell j."""
    totals: dict[str, float] = {}
    for task, k in zip(tasks, sizes, strict=True):
        if k > 0:
            totals[task] = totals.get(task, 0.0) + k
    return np.array(
        [k / totals[t] / len(totals) if k > 0 else 0.0 for t, k in zip(tasks, sizes, strict=True)]
    )


def task_balanced_weights(task_counts: list[dict[str, int]]) -> F64:
    """The datasets' shares under task balance: the sum of their (dataset, task) cells.

    `task_counts[i]` maps task -> eligible episodes of that task in dataset i.
    """
    owner = [i for i, counts in enumerate(task_counts) for _ in counts]
    tasks = [t for counts in task_counts for t in counts]
    cells = task_cell_weights(tasks, [float(k) for counts in task_counts for k in counts.values()])
    p = np.zeros(len(task_counts))
    np.add.at(p, np.array(owner, dtype=np.int64), cells)
    return p


def quality_weights(success: F64, diversity: F64, sizes: F64) -> tuple[F64, list[str]]:
    """p ∝ success rate × diversity (the course's quality-weighted mix).

    success: success rate over known outcomes; diversity: mean pairwise fingerprint distance,
    divided by the largest among the datasets (so both factors are in [0, 1]). A factor that is
    unknown (NaN) for a dataset takes the mean of the known ones, and the notes say so; when it
    is unknown everywhere it is left out (factor 1).
    """
    notes: list[str] = []
    factors = []
    for name, f in (("success rate", success), ("diversity", diversity)):
        f = np.asarray(f, dtype=np.float64).copy()
        if name == "diversity" and np.isfinite(f).any() and np.nanmax(f) > 0:
            f = f / np.nanmax(f)
        known = np.isfinite(f) & (sizes > 0)
        if not known.any():
            notes.append(f"{name} is unknown for every dataset: left out of the weights")
            f = np.ones_like(f)
        elif not known[sizes > 0].all():
            fill = float(f[known].mean())
            notes.append(f"{name} unknown for some datasets: they get the mean {fill:.3f}")
            f = np.where(np.isfinite(f), f, fill)
        factors.append(f)
    w = factors[0] * factors[1] * (sizes > 0)
    if w.sum() <= 0:
        notes.append("every quality product is 0: falling back to uniform")
        return uniform_weights(sizes), notes
    return w / w.sum(), notes


def cap_epochs(weights: F64, sizes: F64, n: int, max_epochs: float) -> tuple[F64, list[int]]:
    """UniMax-style cap: no dataset gets more than max_epochs × its size samples; the excess
    goes to the others in proportion to their weights. Returns (weights, capped indices)."""
    p = np.asarray(weights, dtype=np.float64).copy()
    caps = max_epochs * np.asarray(sizes, dtype=np.float64) / n
    capped: list[int] = []
    for _ in range(len(p)):
        over = [int(i) for i in np.flatnonzero(p > caps + 1e-15) if int(i) not in capped]
        if not over:
            break
        capped += over
        fixed = np.zeros(len(p), dtype=bool)
        fixed[capped] = True
        p[fixed] = caps[fixed]
        free = ~fixed & (p > 0)
        rest = 1.0 - p[fixed].sum()
        if not free.any() or rest <= 0:
            break
        p[free] = p[free] / p[free].sum() * rest
    if p.sum() < 1.0 - 1e-9:
        raise ValueError(
            f"{n} samples exceed max_epochs × eligible episodes ({int(caps.sum() * n)})"
        )
    return p, sorted(int(i) for i in capped)
