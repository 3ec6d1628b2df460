"""Build a manifest from eligible pools: pure code over arrays, no I/O.

The manifest holds the parameters, per-dataset weights, counts, repeats, eligibility figures,
warnings and the entries. It is deterministic for the same parameters and eligible set: pools
are sorted by name, episodes by id, and every draw is seeded by (seed, dataset).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from service.mixing import budget, groups, sampling, weights

MCAP_URL = "/episodes/{id}/mcap"

Strategy = Literal[
    "uniform", "proportional", "temperature", "task-balanced", "quality-weighted", "weights"
]


@dataclass
class Pool:
    """The eligible episodes of one dataset, sorted by id, as aligned arrays.

    `tasks` holds codes into `task_names`; `keep` (with trim) holds each episode's keep range,
    NaN where it has none.
    """

    dataset: str
    ids: npt.NDArray[Any]  # S32
    tasks: npt.NDArray[np.int32]
    sha256: npt.NDArray[Any]  # S64, hex
    steps: npt.NDArray[np.float64]
    task_names: Sequence[str] = ()
    excluded: dict[str, int] = field(default_factory=dict)
    success_rate: float = math.nan
    diversity: float = math.nan
    keep: npt.NDArray[np.float64] | None = None
    # The group of each episode when a mix groups by something other than the dataset: codes
    # into `group_names` (service/mixing/groups.py).
    groups: npt.NDArray[np.int32] | None = None
    group_names: Sequence[str] = ()
    # Each episode's outcome (-1 unknown, 0 failed, 1 succeeded): quality-weighted groups.
    outcomes: npt.NDArray[np.int8] | None = None
    _digest: bytes | None = None

    @classmethod
    def of(
        cls,
        dataset: str,
        ids: Sequence[str],
        tasks: Sequence[str],
        sha256: Sequence[str],
        steps: Sequence[float],
        **kw: Any,
    ) -> Pool:
        """A pool from plain lists (tests, benchmarks); sorted by id as the index keeps them."""
        order = np.argsort(np.array(ids, dtype="S32"), kind="stable")
        names = sorted(set(tasks))
        code = {t: i for i, t in enumerate(names)}
        return cls(
            dataset,
            np.array(ids, dtype="S32")[order],
            np.array([code[t] for t in tasks], dtype=np.int32)[order],
            np.array(sha256, dtype="S64")[order],
            np.array(steps, dtype=np.float64)[order],
            names,
            **kw,
        )

    def __len__(self) -> int:
        return int(self.ids.size)

    def size(self, size_by: str) -> float:
        return float(self.steps.sum()) if size_by == "steps" else float(len(self))

    def task_counts(self) -> dict[str, int]:
        counts = np.bincount(self.tasks, minlength=0) if len(self) else np.empty(0, np.int64)
        return {self.task_names[c]: int(k) for c, k in enumerate(counts.tolist()) if k}

    def digest(self) -> bytes:
        """sha256 of the eligible ids, once per pool."""
        if self._digest is None:
            h = hashlib.sha256(self.dataset.encode() + b"\0")
            h.update(np.ascontiguousarray(self.ids).tobytes())
            self._digest = h.digest()
        return self._digest


@dataclass(frozen=True)
class MixParams:
    strategy: Strategy = "temperature"
    T: float | None = None
    alpha: float | None = None
    n: int = 1000
    seed: int = 0
    size_by: Literal["episodes", "steps"] = "episodes"
    max_epochs: float | None = None
    allocation: Literal["exact", "multinomial"] = "exact"
    replacement: bool = False
    trim: bool = False
    stats: bool = True  # per-dataset normalisation statistics of the chosen episodes
    group_by: str = "dataset"  # or task, embodiment, robot_id, operator, a metadata key
    within: Literal["proportional", "equal"] = "proportional"
    weight_set: str | None = None  # strategy=weights: the stored set's name and version
    weight_set_version: int | None = None
    missing: str = "zero"  # strategy=weights: groups the set does not list
    budget: float | None = None  # at most this fraction of the eligible episodes (or steps)
    budget_steps: int | None = None

    def canonical(self) -> dict[str, Any]:
        """The parameters as JSON can hold them: T = inf is echoed as the string "inf". The
        parameters added after the first manifests appear only when set, so earlier manifests'
        ids stay what they were."""
        return {
            k: ("inf" if isinstance(v, float) and math.isinf(v) else v)
            for k, v in self.__dict__.items()
            if k not in LATER_DEFAULTS or v != LATER_DEFAULTS[k]
        }


LATER_DEFAULTS: dict[str, Any] = {
    "group_by": "dataset",
    "within": "proportional",
    "weight_set": None,
    "weight_set_version": None,
    "missing": "zero",
    "budget": None,
    "budget_steps": None,
}


def _weights(pools: list[Pool], p: MixParams) -> tuple[np.ndarray, list[str]]:
    """Per-dataset weights of every strategy but task-balanced (which weights cells)."""
    sizes = np.array([pool.size(p.size_by) for pool in pools])
    notes: list[str] = []
    if p.strategy == "uniform":
        return weights.uniform_weights(sizes), notes
    if p.strategy == "proportional":
        return weights.proportional_weights(sizes), notes
    if p.strategy == "temperature":
        if p.alpha is not None:
            return weights.exponent_weights(sizes, p.alpha), notes
        t = 1.0 if p.T is None else p.T
        if t < 1:
            notes.append(
                f"T={t:g} < 1 concentrates weight on the largest datasets (p ∝ n^(1/T)); "
                "use T > 1 to upweight small ones"
            )
        return weights.temperature_weights(sizes, t), notes
    success = np.array([pool.success_rate for pool in pools])
    diversity = np.array([pool.diversity for pool in pools])
    w, q_notes = weights.quality_weights(success, diversity, sizes)
    return w, notes + q_notes


@dataclass
class Plan:
    """A manifest without its entries materialised: `head` plus, in order, for each entry
    the pool index and the episode's position in that pool."""

    head: dict[str, Any]
    pool_index: np.ndarray
    position: np.ndarray

    def slice(self, lo: int, hi: int) -> Plan:
        return Plan(self.head, self.pool_index[lo:hi], self.position[lo:hi])


@dataclass
class _Cells:
    """What a mix apportions over: one cell per dataset, or per (dataset, group) when it
    weighs groups (tasks for task-balanced). `members[j]` holds the pool positions cell j
    draws from; `group[j]` its group value (None for a whole dataset)."""

    pool: list[int]
    group: list[str | None]
    members: list[np.ndarray | None]  # None: the whole pool
    weights: np.ndarray
    sizes: np.ndarray  # eligible episodes per cell (for max_epochs and budgets)
    key: str = "dataset"  # what the cells group by
    group_weights: dict[str, float] = field(default_factory=dict)

    def rng(self, j: int, seed: int, dataset: str) -> np.random.Generator:
        group = self.group[j]
        if group is None:
            return sampling.dataset_rng(seed, dataset)
        # Tasks keep the (dataset, task) seeds of the first task-balanced manifests.
        tag = group if self.key == "task" else f"{self.key}={group}"
        return sampling.dataset_rng(seed, f"{dataset}\0{tag}")

    def steps(self, j: int, pools: list[Pool]) -> np.ndarray:
        pool = pools[self.pool[j]]
        members = self.members[j]
        return pool.steps if members is None else pool.steps[members]


def _cells(
    pools: list[Pool], p: MixParams, stored: dict[str, float] | None
) -> tuple[_Cells, list[str]]:
    key = "task" if p.strategy == "task-balanced" else p.group_by
    if p.strategy == "task-balanced" and p.group_by not in (groups.BY_DATASET, "task"):
        raise ValueError("task-balanced groups by task; for other groups use strategy=uniform")
    if key == groups.BY_DATASET:
        if p.strategy == "weights":
            assert stored is not None
            sizes = np.array([pool.size(p.size_by) for pool in pools])
            w, notes = groups.from_set(
                [pool.dataset for pool in pools], sizes, stored, p.missing, temperature=p.T
            )
        else:
            w, notes = _weights(pools, p)
        sizes = np.array([len(pool) for pool in pools], dtype=float)
        n = len(pools)
        return _Cells(list(range(n)), [None] * n, [None] * n, w, sizes), notes
    cells = groups.cells_of(
        [pool.tasks if key == "task" else pool.groups for pool in pools],
        [pool.task_names if key == "task" else pool.group_names for pool in pools],
        [pool.steps for pool in pools],
    )
    names, sizes = groups.sizes_by_group(cells, p.size_by)
    if p.strategy == "quality-weighted":
        gw, notes = _group_quality(cells, pools, names, sizes)
    else:
        gw, notes = groups.group_weights(
            names, sizes, p.strategy, temperature=p.T, alpha=p.alpha, stored=stored,
            missing=p.missing,
        )  # fmt: skip
    if p.strategy == "temperature" and p.alpha is None and p.T is not None and p.T < 1:
        notes.append(f"T={p.T:g} < 1 concentrates weight on the largest groups")
    by_name = dict(zip(names, gw.tolist(), strict=True))
    w = groups.cell_weights(cells, by_name, p.within)
    return (
        _Cells(
            [c.pool for c in cells],
            [c.group for c in cells],
            [c.members for c in cells],
            w,
            np.array([c.episodes for c in cells], dtype=float),
            key,
            by_name,
        ),
        notes,
    )


def _group_quality(
    cells: list[groups.Cell], pools: list[Pool], names: list[str], sizes: np.ndarray
) -> tuple[np.ndarray, list[str]]:
    """quality-weighted over groups: ∝ each group's success rate over its known outcomes.
    Diversity is measured per dataset (fingerprint samples), not per group, so it is left
    out, and the notes say so."""
    known = dict.fromkeys(names, 0)
    ok = dict.fromkeys(names, 0)
    for c in cells:
        o = pools[c.pool].outcomes
        if o is None:
            continue
        mine = o[c.members]
        known[c.group] += int((mine >= 0).sum())
        ok[c.group] += int((mine == 1).sum())
    success = np.array([ok[g] / known[g] if known[g] else np.nan for g in names])
    w, notes = weights.quality_weights(success, np.full(len(names), np.nan), sizes)
    notes = [n.replace("every dataset", "every group").replace("some datasets", "some groups")
             for n in notes if not n.startswith("diversity")]  # fmt: skip
    notes.append("quality-weighted groups weigh by success rate only: diversity is per dataset")
    return w, notes


def _budgeted(
    cells: _Cells, pools: list[Pool], p: MixParams
) -> tuple[list[np.ndarray], dict[str, Any]]:
    """Per cell, the positions a budgeted mix takes (each episode at most once)."""
    in_steps = p.budget_steps is not None or p.size_by == "steps"
    capacity = np.array(
        [float(cells.steps(j, pools).sum()) if in_steps else cells.sizes[j] for j in
         range(len(cells.pool))]
    )  # fmt: skip
    eligible = float(capacity.sum())
    total = float(p.budget_steps) if p.budget_steps is not None else float(p.budget or 0) * eligible
    shares = budget.fill(cells.weights, capacity, total)
    picks: list[np.ndarray] = []
    if in_steps:
        for j in range(len(cells.pool)):
            rng = cells.rng(j, p.seed, pools[cells.pool[j]].dataset)
            picks.append(budget.step_prefix(cells.steps(j, pools), float(shares[j]), rng))
    else:
        counts = budget.episode_counts(shares, cells.sizes.astype(np.int64))
        for j in range(len(cells.pool)):
            rng = cells.rng(j, p.seed, pools[cells.pool[j]].dataset)
            picks.append(budget.draw_without_replacement(int(cells.sizes[j]), int(counts[j]), rng))
    amounts = [
        float(cells.steps(j, pools)[idx].sum()) if in_steps else float(idx.size)
        for j, idx in enumerate(picks)
    ]
    taken = sum(amounts)
    per: dict[str, dict[str, float]] = {}
    for j, amount in enumerate(amounts):  # realised per group (per dataset without group_by)
        label = cells.group[j] if cells.group[j] is not None else pools[cells.pool[j]].dataset
        row = per.setdefault(str(label), {"taken": 0.0, "eligible": 0.0})
        row["taken"] += amount
        row["eligible"] += float(capacity[j])
    for row in per.values():
        row["fraction"] = row["taken"] / row["eligible"] if row["eligible"] else 0.0
    head = {
        "unit": "steps" if in_steps else "episodes",
        "requested": p.budget_steps if p.budget_steps is not None else p.budget,
        "eligible": eligible,
        "target": total,
        "taken": taken,
        "fraction": taken / eligible if eligible else 0.0,
        "per_group": dict(sorted(per.items())),
    }
    return picks, head


def plan(
    pools: list[Pool], p: MixParams, stored: dict[str, float] | None = None
) -> tuple[Plan, list[Pool]]:
    """`stored`: the weights of the weight set strategy=weights names (group -> weight)."""
    pools = sorted(pools, key=lambda x: x.dataset)
    warnings: list[str] = []
    empty = [pool.dataset for pool in pools if not len(pool)]
    if empty:
        warnings.append(f"no eligible episode in: {', '.join(empty)}")
    cells, notes = _cells(pools, p, stored)
    warnings += notes
    w = cells.weights
    capped: list[int] = []
    budgeted = p.budget is not None or p.budget_steps is not None
    if budgeted and (p.max_epochs is not None or p.replacement):
        raise ValueError("a budget takes each episode at most once: no max_epochs, replacement")
    if p.max_epochs is not None and w.sum() > 0:
        w, capped = weights.cap_epochs(w, cells.sizes, p.n, p.max_epochs)
        if capped:
            names = ", ".join(sorted({pools[cells.pool[j]].dataset for j in capped}))
            warnings.append(
                f"capped at {p.max_epochs:g} epochs: {names}; their excess weight went to the "
                "other datasets"
            )
    if w.size == 0 or w.sum() <= 0:
        raise ValueError("no eligible episodes in any dataset")
    budget_head: dict[str, Any] | None = None
    if budgeted:
        drawn, budget_head = _budgeted(cells, pools, p)
    else:
        counts = (
            sampling.apportion(w, p.n)
            if p.allocation == "exact"
            else sampling.multinomial(w, p.n, p.seed)
        )
        drawn = []
        for j, i in enumerate(cells.pool):
            members = cells.members[j]
            size = len(pools[i]) if members is None else members.size
            rng = cells.rng(j, p.seed, pools[i].dataset)
            drawn.append(sampling.draw(size, int(counts[j]), rng, replacement=p.replacement))
    per: dict[str, dict[str, Any]] = {}
    picks: list[list[np.ndarray]] = [[] for _ in pools]
    task_counts: list[dict[str, int]] = [{} for _ in pools]
    for j, i in enumerate(cells.pool):
        members, idx = cells.members[j], drawn[j]
        picks[i].append(idx if members is None else members[idx])
        group = cells.group[j]
        if group is not None:
            task_counts[i][group] = int(idx.size)
    pool_parts, pos_parts = [], []
    capped_pools = {cells.pool[j] for j in capped}
    for i, pool in enumerate(pools):
        idx = np.concatenate(picks[i]) if picks[i] else np.empty(0, dtype=np.int64)
        k = int(idx.size)
        weight = float(sum(w[j] for j, pi in enumerate(cells.pool) if pi == i))
        rep, most = sampling.repeats(idx)
        per[pool.dataset] = {
            "weight": weight,
            "count": k,
            "eligible": len(pool),
            "excluded": dict(sorted(pool.excluded.items())),
            "repeats": rep,
            "max_uses": most,
            "epochs": k / len(pool) if len(pool) else 0.0,
            "capped": i in capped_pools,
        }
        if p.strategy == "task-balanced":
            per[pool.dataset]["tasks"] = dict(sorted(task_counts[i].items()))
        elif cells.key != groups.BY_DATASET:
            per[pool.dataset]["groups"] = dict(sorted(task_counts[i].items()))
        if most > 3:
            warnings.append(f"{pool.dataset}: one episode is used {most} times (heavy repetition)")
        pool_parts.append(np.full(idx.size, i, dtype=np.int64))
        pos_parts.append(idx.astype(np.int64))
    pool_index = np.concatenate(pool_parts) if pool_parts else np.empty(0, dtype=np.int64)
    position = np.concatenate(pos_parts) if pos_parts else np.empty(0, dtype=np.int64)
    # Interleave datasets reproducibly, so a trainer reading a prefix gets the mix.
    order = np.random.default_rng([p.seed, 0x5EED]).permutation(pool_index.size)
    head = {
        "id": manifest_id(pools, p),
        "params": p.canonical(),
        "weights": {d: v["weight"] for d, v in per.items()},
        "counts": {d: v["count"] for d, v in per.items()},
        "datasets": per,
        "warnings": warnings,
        "n": int(pool_index.size),
    }
    if p.strategy == "task-balanced":
        shares: dict[str, int] = {}
        for tc in task_counts:
            for t, k in tc.items():
                shares[t] = shares.get(t, 0) + k
        head["tasks"] = dict(sorted(shares.items()))
    elif cells.key != groups.BY_DATASET:
        head["group_by"] = cells.key
        head["groups"] = _group_table(cells, pools, drawn, p.size_by)
    if budget_head is not None:
        head["budget"] = budget_head
    return Plan(head, pool_index[order], position[order]), pools


def _group_table(
    cells: _Cells, pools: list[Pool], drawn: list[np.ndarray], size_by: str
) -> dict[str, dict[str, Any]]:
    """Per group: its weight, entries, eligible episodes and size, and entries per dataset."""
    out: dict[str, dict[str, Any]] = {}
    for j, i in enumerate(cells.pool):
        group = cells.group[j] or ""
        row = out.setdefault(
            group,
            {"weight": cells.group_weights.get(group, 0.0), "count": 0, "eligible": 0,
             "size": 0.0, "datasets": {}},
        )  # fmt: skip
        steps = cells.steps(j, pools)
        row["count"] += int(drawn[j].size)
        row["eligible"] += int(cells.sizes[j])
        row["size"] += float(steps.sum()) if size_by == "steps" else float(cells.sizes[j])
        row["datasets"][pools[i].dataset] = int(drawn[j].size)
    return dict(sorted(out.items()))


ENTRY_COLUMNS = ("episode_id", "dataset", "task", "sha256")


def columns(
    pl: Plan, pools: list[Pool], table: list[str], names: Sequence[str] | None = None
) -> dict[str, npt.NDArray[Any]]:
    """The entries as aligned arrays in manifest order: episode_id (S32), dataset (index into
    the sorted pools), task (code into `table`, see task_table), sha256 (S64, hex) and keep
    when trimmed. `names` limits it to those columns (a streamed manifest asks one at a time)."""
    trim = any(pool.keep is not None for pool in pools)
    wanted = set(names) if names is not None else {*ENTRY_COLUMNS, *(("keep",) if trim else ())}
    n = pl.pool_index.size
    shapes: dict[str, tuple[Any, Any]] = {
        "episode_id": ("S32", b""),
        "sha256": ("S64", b""),
        "task": (np.uint32, 0),
    }
    out: dict[str, npt.NDArray[Any]] = {
        name: np.full(n, fill, dtype=dtype)
        for name, (dtype, fill) in shapes.items()
        if name in wanted
    }
    if "dataset" in wanted:
        out["dataset"] = pl.pool_index.astype(np.uint32)
    if "keep" in wanted and trim:
        out["keep"] = np.full((n, 2), math.nan)
    code = {t: i for i, t in enumerate(table)}
    for _, pool, sel in _groups(pl, pools):
        at = pl.position[sel]
        if "episode_id" in out:
            out["episode_id"][sel] = pool.ids[at]
        if "sha256" in out:
            out["sha256"][sel] = pool.sha256[at]
        if "task" in out:
            local = np.array([code.get(t, 0) for t in pool.task_names], dtype=np.uint32)
            out["task"][sel] = local[pool.tasks[at]]
        if "keep" in out and pool.keep is not None:
            out["keep"][sel] = pool.keep[at]
    return out


def _groups(pl: Plan, pools: list[Pool]) -> list[tuple[int, Pool, npt.NDArray[np.int64]]]:
    """(pool index, pool, the manifest positions of its entries) for pools with entries."""
    order = np.argsort(pl.pool_index, kind="stable")
    bounds = np.searchsorted(pl.pool_index[order], np.arange(len(pools) + 1)).tolist()
    return [
        (i, pool, order[bounds[i] : bounds[i + 1]])
        for i, pool in enumerate(pools)
        if bounds[i + 1] > bounds[i]
    ]


def chosen(pl: Plan, pools: list[Pool]) -> dict[int, npt.NDArray[np.int64]]:
    """Per pool index, the sorted distinct positions its entries use."""
    out = {}
    for i, pool, sel in _groups(pl, pools):
        used = np.bincount(pl.position[sel], minlength=len(pool))
        out[i] = np.flatnonzero(used)
    return out


def task_table(pools: list[Pool]) -> list[str]:
    """The task names the pools use, sorted: a manifest's task codes index this."""
    used: set[str] = set()
    for pool in pools:
        if len(pool):
            present = np.flatnonzero(np.bincount(pool.tasks)).tolist()
            used.update(pool.task_names[c] for c in present)
    return sorted(used)


def manifest_id(pools: list[Pool], p: MixParams, label_revision: int = 0) -> str:
    """Content address of (parameters, eligible set, label revision): same inputs, same id.
    A revision of 0 (no episode of these datasets was ever edited) adds nothing, so ids from
    before edits existed stay what they were."""
    h = hashlib.sha256(json.dumps(p.canonical(), sort_keys=True).encode())
    for pool in sorted(pools, key=lambda x: x.dataset):
        h.update(pool.digest())
    if label_revision:
        h.update(b"labels:%d" % label_revision)
    return "mix_" + h.hexdigest()[:24]


def weight_table(pools: list[Pool], temps: list[float], size_by: str) -> dict[str, Any]:
    sizes = np.array([pool.size(size_by) for pool in sorted(pools, key=lambda x: x.dataset)])
    names = [pool.dataset for pool in sorted(pools, key=lambda x: x.dataset)]
    return {
        "sizes": dict(zip(names, sizes.tolist(), strict=True)),
        "size_by": size_by,
        "temperatures": {
            ("inf" if math.isinf(t) else f"{t:g}"): dict(
                zip(names, weights.temperature_weights(sizes, t).tolist(), strict=True)
            )
            for t in temps
        },
    }


def exports(pl: Plan, pools: list[Pool], head: dict[str, Any]) -> dict[str, Any]:
    """The weights in the shapes trainers already use."""
    lerobot = {
        pool.dataset: np.sort(pl.position[sel]).tolist() for _, pool, sel in _groups(pl, pools)
    }
    return {
        "octo": [[d, w] for d, w in head["weights"].items()],  # [(dataset, weight), ...]
        "lerobot": lerobot,  # episode indices (positions in the eligible pool) per dataset
    }
