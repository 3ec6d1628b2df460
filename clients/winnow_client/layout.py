"""A dataset's dimension order, and each episode's vectors read in it by name.

The episodes of one dataset are combined column by column: in its statistics, its normalisation
and a trainer's batches. A driver update that lists the joints in another order, or a JSON
writer whose keys come out in another order, would silently swap columns between episodes.
So each role (actions, observations) of a dataset has one order of dimension names, pinned by
the server from the first episode it scores (or set in the dataset's config), and every
episode's stream is read in it, the same way on the server and in this client:

- the same names in the same order: the stream as it is;
- the same names in another order: its columns are put in the dataset's order;
- other names (another robot, a renamed joint, another width): it does not fit. The server
  flags it `dimension_mismatch`, which keeps it out of the statistics and of manifests; this
  client's reader refuses it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

MAX_NAMES = 4096  # dimension names a dataset's order may hold
SHOWN = 6  # names listed in a mismatch's explanation


@dataclass(frozen=True)
class Fit:
    """How an episode's dimension names fit the dataset's order."""

    order: list[int] | None = None  # the episode's columns in the dataset's order; None: as is
    mismatch: str | None = None  # why it does not fit; None where it does

    @property
    def reordered(self) -> bool:
        return self.order is not None


def fit(names: Sequence[str], wanted: Sequence[str]) -> Fit:
    names, wanted = list(names), list(wanted)
    if names == wanted:
        return Fit()
    if len(set(names)) == len(names) == len(wanted) and set(names) == set(wanted):
        col = {n: i for i, n in enumerate(names)}
        return Fit(order=[col[n] for n in wanted])
    return Fit(mismatch=_why(names, wanted))


def arranged(
    values: npt.NDArray[np.float64], names: Sequence[str], wanted: Sequence[str] | None
) -> tuple[npt.NDArray[np.float64], list[str], Fit]:
    """(values, names) in the order `wanted` where they fit it (unchanged where they do not,
    or where no order is given), and the fit."""
    if not wanted or not values.shape[0]:
        return values, list(names), Fit()
    f = fit(names, wanted)
    if f.order is None:
        return values, list(names), f
    return np.ascontiguousarray(values[:, f.order]), list(wanted), f


def without(
    values: npt.NDArray[np.float64], names: Sequence[str], drop: Sequence[str]
) -> tuple[npt.NDArray[np.float64], list[str], list[str]]:
    """(values, names) without the dimensions named in `drop` (a joint that never has a
    reading, a constant effort), and the names left out."""
    gone = set(drop)
    keep = [i for i, n in enumerate(names) if n not in gone]
    if len(keep) == len(names):
        return values, list(names), []
    left_out = [n for n in names if n in gone]
    kept = values[:, keep] if values.ndim == 2 else values
    return np.ascontiguousarray(kept), [names[i] for i in keep], left_out


def _listed(names: Sequence[str]) -> str:
    shown = ", ".join(n[:40] for n in names[:SHOWN])
    return shown + (f", … ({len(names)} in all)" if len(names) > SHOWN else "")


def _why(names: list[str], wanted: list[str]) -> str:
    absent = [n for n in wanted if n not in set(names)]
    extra = [n for n in names if n not in set(wanted)]
    said = [f"its {len(names)} dimensions do not match the dataset's {len(wanted)}"]
    if absent:
        said.append(f"missing {_listed(absent)}")
    if extra:
        said.append(f"not in the dataset's order: {_listed(extra)}")
    if not absent and not extra:  # the same names, one of them listed twice
        said.append(f"the names repeat: {_listed(names)}")
    return "; ".join(said)
