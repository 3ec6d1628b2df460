"""Build a manifest from eligible pools: pure code over arrays, no I/O.

The manifest holds the parameters, per-dataset weights, counts, repeats, eligibility figures,
warnings and the entries. It is deterministic for the same parameters and eligible set: pools
are sorted by name, episodes by id, and every draw is seeded by (seed, dataset).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from service.mixing import sampling, weights

MCAP_URL = "/episodes/{id}/mcap"

Strategy = Literal["uniform", "proportional", "temperature", "task-balanced", "quality-weighted"]


@dataclass
class Pool:
    """The eligible episodes of one dataset, sorted by id."""

    dataset: str
    ids: list[str]
    tasks: list[str]
    sha256: list[str]
    steps: list[float]
    excluded: dict[str, int] = field(default_factory=dict)
    success_rate: float = math.nan
    diversity: float = math.nan
    keep: list[tuple[float, float] | None] | None = None
    _fragments: list[bytes] | None = None

    def fragments(self) -> list[bytes]:
        """Each episode's entry, JSON-encoded once per cached pool."""
        if self._fragments is None:
            # Ids and digests are hex; only names and tasks need JSON escaping (once each).
            dataset = json.dumps(self.dataset)
            task_json: dict[str, str] = {}
            url_head, url_tail = MCAP_URL.split("{id}")
            self._fragments = []
            for eid, task, sha in zip(self.ids, self.tasks, self.sha256, strict=True):
                t = task_json.get(task)
                if t is None:
                    t = task_json[task] = json.dumps(task)
                self._fragments.append(
                    f'{{"episode_id":"{eid}","dataset":{dataset},"task":{t},'
                    f'"mcap_url":"{url_head}{eid}{url_tail}","sha256":"{sha}"}}'.encode()
                )
        return self._fragments

    def size(self, size_by: str) -> float:
        return float(sum(self.steps)) if size_by == "steps" else float(len(self.ids))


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

    def canonical(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items()}


def _weights(pools: list[Pool], p: MixParams) -> tuple[np.ndarray, list[str]]:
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
    if p.strategy == "task-balanced":
        counts = []
        for pool in pools:
            c: dict[str, int] = {}
            for task in pool.tasks:
                c[task] = c.get(task, 0) + 1
            counts.append(c)
        return weights.task_balanced_weights(counts), notes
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


def plan(pools: list[Pool], p: MixParams) -> tuple[Plan, list[Pool]]:
    pools = sorted(pools, key=lambda x: x.dataset)
    warnings: list[str] = []
    empty = [pool.dataset for pool in pools if not pool.ids]
    if empty:
        warnings.append(f"no eligible episode in: {', '.join(empty)}")
    w, notes = _weights(pools, p)
    warnings += notes
    capped: list[int] = []
    if p.max_epochs is not None and w.sum() > 0:
        sizes = np.array([len(pool.ids) for pool in pools], dtype=float)
        w, capped = weights.cap_epochs(w, sizes, p.n, p.max_epochs)
        if capped:
            names = ", ".join(pools[i].dataset for i in capped)
            warnings.append(
                f"capped at {p.max_epochs:g} epochs: {names}; their excess weight went to the "
                "other datasets"
            )
    if w.sum() <= 0:
        raise ValueError("no eligible episodes in any dataset")
    counts = (
        sampling.apportion(w, p.n)
        if p.allocation == "exact"
        else sampling.multinomial(w, p.n, p.seed)
    )
    per: dict[str, dict[str, Any]] = {}
    pool_parts, pos_parts = [], []
    for i, pool in enumerate(pools):
        k = int(counts[i])
        idx = sampling.draw(
            len(pool.ids), k, sampling.dataset_rng(p.seed, pool.dataset), replacement=p.replacement
        )
        rep, most = sampling.repeats(idx)
        per[pool.dataset] = {
            "weight": float(w[i]),
            "count": k,
            "eligible": len(pool.ids),
            "excluded": dict(sorted(pool.excluded.items())),
            "repeats": rep,
            "max_uses": most,
            "epochs": k / len(pool.ids) if pool.ids else 0.0,
            "capped": i in capped,
        }
        if most > 3:
            warnings.append(f"{pool.dataset}: one episode is used {most} times (heavy repetition)")
        pool_parts.append(np.full(idx.size, i, dtype=np.int64))
        pos_parts.append(idx)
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
    return Plan(head, pool_index[order], position[order]), pools


def _entry(pool: Pool, j: int, trim: bool, mcap_url: str) -> dict[str, Any]:
    eid = pool.ids[j]
    entry: dict[str, Any] = {
        "episode_id": eid,
        "dataset": pool.dataset,
        "task": pool.tasks[j],
        "mcap_url": mcap_url.format(id=eid),
        "sha256": pool.sha256[j],
    }
    keep = pool.keep[j] if trim and pool.keep is not None else None
    if keep is not None:
        entry["keep"] = list(keep)
    return entry


def build(pools: list[Pool], p: MixParams, mcap_url: str = MCAP_URL) -> dict[str, Any]:
    """The manifest as a dict (entries materialised)."""
    pl, pools = plan(pools, p)
    return materialise(pl, pools, p, mcap_url)


def materialise(
    pl: Plan, pools: list[Pool], p: MixParams, mcap_url: str = MCAP_URL
) -> dict[str, Any]:
    entries = [
        _entry(pools[i], j, p.trim, mcap_url)
        for i, j in zip(pl.pool_index.tolist(), pl.position.tolist(), strict=True)
    ]
    return {**pl.head, "entries": entries}


def encode(pl: Plan, pools: list[Pool], p: MixParams) -> bytes:
    """The manifest as compact JSON bytes, joined from each episode's pre-encoded entry: the
    same document `build` gives, without building 10^5 dicts per request."""
    if p.trim:
        entries = [
            _entry(pools[i], j, True, MCAP_URL)
            for i, j in zip(pl.pool_index.tolist(), pl.position.tolist(), strict=True)
        ]
        return json.dumps({**pl.head, "entries": entries}, separators=(",", ":")).encode()
    offsets = np.cumsum([0] + [len(pool.ids) for pool in pools])
    fragments: list[bytes] = []
    for pool in pools:
        fragments += pool.fragments()
    flat = (offsets[pl.pool_index] + pl.position).tolist()
    head = json.dumps(pl.head, separators=(",", ":"), allow_nan=False).encode()
    return head[:-1] + b',"entries":[' + b",".join([fragments[g] for g in flat]) + b"]}"


def manifest_id(pools: list[Pool], p: MixParams) -> str:
    """Content address of (parameters, eligible set): same inputs, same id."""
    h = hashlib.sha256(json.dumps(p.canonical(), sort_keys=True).encode())
    for pool in sorted(pools, key=lambda x: x.dataset):
        h.update(pool.dataset.encode() + b"\0")
        h.update("\n".join(pool.ids).encode() + b"\1")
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


def to_ndjson(manifest: dict[str, Any]) -> list[bytes]:
    """Header line (everything but the entries), then one line per entry."""
    head = {k: v for k, v in manifest.items() if k != "entries"}
    return [json.dumps(head).encode() + b"\n"] + [
        json.dumps(e).encode() + b"\n" for e in manifest["entries"]
    ]


def exports(manifest: dict[str, Any], pools: list[Pool]) -> dict[str, Any]:
    """The weights in the shapes trainers already use."""
    index = {pool.dataset: {eid: i for i, eid in enumerate(pool.ids)} for pool in pools}
    lerobot: dict[str, list[int]] = {}
    for e in manifest["entries"]:
        lerobot.setdefault(e["dataset"], []).append(index[e["dataset"]][e["episode_id"]])
    return {
        "octo": [[d, w] for d, w in manifest["weights"].items()],  # [(dataset, weight), ...]
        "lerobot": {d: sorted(v) for d, v in lerobot.items()},  # episode indices per dataset
    }
