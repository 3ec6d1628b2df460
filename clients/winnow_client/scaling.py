"""Scaling-law fits (course 86.6): performance against data size in log-log space."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

# Two-sided 95 % Student t quantiles by degrees of freedom; above 30 the normal's 1.96 is
# within 2 % and is used.
_T95 = {
    1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306,
    9: 2.262, 10: 2.228, 11: 2.201, 12: 2.179, 13: 2.160, 14: 2.145, 15: 2.131, 16: 2.120,
    17: 2.110, 18: 2.101, 19: 2.093, 20: 2.086, 21: 2.080, 22: 2.074, 23: 2.069, 24: 2.064,
    25: 2.060, 26: 2.056, 27: 2.052, 28: 2.048, 29: 2.045, 30: 2.042,
}  # fmt: skip


@dataclass(frozen=True)
class PowerLaw:
    exponent: float  # b in performance = a · size^b
    coefficient: float  # a
    ci95: tuple[float, float]  # of the exponent
    r2: float
    points: int

    def predict(self, size: float) -> float:
        return float(self.coefficient * size**self.exponent)


def fit_power_law(sizes: npt.ArrayLike, performance: npt.ArrayLike) -> PowerLaw:
    """Least squares on log(performance) = log(a) + b·log(size), with the exponent's 95 %
    confidence interval from its standard error and Student's t (n - 2 degrees of freedom).
    Needs at least 3 points with positive size and performance."""
    n_raw = np.asarray(sizes, dtype=np.float64)
    p_raw = np.asarray(performance, dtype=np.float64)
    if n_raw.shape != p_raw.shape or n_raw.size < 3:
        raise ValueError("need at least 3 (size, performance) pairs")
    if not (np.all(n_raw > 0) and np.all(p_raw > 0)):
        raise ValueError("sizes and performance must be positive (the fit is in log-log space)")
    x, y = np.log(n_raw), np.log(p_raw)
    xm, ym = x.mean(), y.mean()
    sxx = float(((x - xm) ** 2).sum())
    if sxx == 0:
        raise ValueError("sizes must not all be equal")
    b = float(((x - xm) * (y - ym)).sum() / sxx)
    a = float(ym - b * xm)
    resid = y - (a + b * x)
    dof = x.size - 2
    sse = float((resid**2).sum())
    se = math.sqrt(sse / dof / sxx) if dof > 0 else float("inf")
    t = _T95.get(dof, 1.96)
    sst = float(((y - ym) ** 2).sum())
    return PowerLaw(
        exponent=b,
        coefficient=math.exp(a),
        ci95=(b - t * se, b + t * se),
        r2=1.0 - sse / sst if sst > 0 else 1.0,
        points=int(x.size),
    )
