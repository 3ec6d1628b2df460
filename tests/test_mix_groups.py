"""Mixes beyond dataset sizes: any grouping, stored weight sets with versions, and budgets."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from service.mixing import budget, groups
from service.mixing.manifest import MixParams, Pool, plan
from tests.conftest import Live
from tests.factory import smooth, upload

REMIX = json.loads((Path(__file__).parents[1] / "docs/weights/remix-rtx.json").read_text())


def _pool(name: str, groups_of: list[str], steps: list[float] | None = None) -> Pool:
    ids = [f"{name}{i:04d}".ljust(32, "0") for i in range(len(groups_of))]
    pool = Pool.of(name, ids, ["t"] * len(ids), ["0" * 64] * len(ids), steps or [10.0] * len(ids))
    names = sorted(set(groups_of))
    codes = np.array([names.index(g) for g in groups_of], dtype=np.int32)
    pool.groups, pool.group_names = codes, names
    return pool


# ---- pure cores ---------------------------------------------------------------------------


def test_a_group_spanning_datasets_is_split_by_its_episodes_or_equally() -> None:
    a = _pool("a", ["r1"] * 6 + ["r2"] * 2)
    b = _pool("b", ["r1"] * 2 + ["r3"] * 4)
    p = MixParams(strategy="uniform", n=300, group_by="robot_id")
    pl, _ = plan([a, b], p)
    table = pl.head["groups"]
    assert {g: row["count"] for g, row in table.items()} == {"r1": 100, "r2": 100, "r3": 100}
    assert table["r1"]["datasets"] == {"a": 75, "b": 25}  # 6 : 2 eligible episodes
    equal, _ = plan([a, b], MixParams(strategy="uniform", n=300, group_by="robot_id",
                                      within="equal"))  # fmt: skip
    assert equal.head["groups"]["r1"]["datasets"] == {"a": 50, "b": 50}
    assert pl.head["group_by"] == "robot_id" and pl.head["n"] == 300


@pytest.mark.parametrize("group_by", ["dataset", "task", "robot_id"])
@pytest.mark.parametrize("strategy", ["uniform", "proportional", "temperature", "weights"])
def test_every_strategy_by_every_grouping_realises_its_group_weights(
    strategy: str, group_by: str
) -> None:
    rng = np.random.default_rng(len(strategy) + len(group_by))
    pools = []
    for d, size in (("a", 40), ("b", 12), ("c", 5)):
        robots = [f"r{int(x)}" for x in rng.integers(0, 4, size)]
        tasks = [f"t{int(x)}" for x in rng.integers(0, 3, size)]
        ids = [f"{d}{i:05d}".ljust(32, "0") for i in range(size)]
        pool = Pool.of(d, ids, tasks, ["0" * 64] * size, [10.0] * size)
        names = sorted(set(robots))
        pool.groups = np.array([names.index(r) for r in robots], dtype=np.int32)
        pool.group_names = names
        pools.append(pool)
    # The group of every eligible episode, and the sizes the strategy weighs.
    members: Counter[str] = Counter()
    for pool in pools:
        for i in range(len(pool)):
            if group_by == "dataset":
                members[pool.dataset] += 1
            elif group_by == "task":
                members[pool.task_names[int(pool.tasks[i])]] += 1
            else:
                assert pool.groups is not None
                members[pool.group_names[int(pool.groups[i])]] += 1
    names = sorted(members)
    sizes = np.array([members[g] for g in names], dtype=float)
    stored = {g: float(k + 1) for k, g in enumerate(names)}
    expected = {
        "uniform": np.full(len(names), 1 / len(names)),
        "proportional": sizes / sizes.sum(),
        "temperature": np.sqrt(sizes) / np.sqrt(sizes).sum(),
        "weights": np.array([stored[g] for g in names]) / sum(stored.values()),
    }[strategy]
    n = 5000
    p = MixParams(
        strategy=strategy,  # type: ignore[arg-type]
        n=n,
        T=2.0 if strategy == "temperature" else None,
        group_by=group_by,
        weight_set="w" if strategy == "weights" else None,
        weight_set_version=1 if strategy == "weights" else None,
    )
    pl, _ = plan(pools, p, stored if strategy == "weights" else None)
    if group_by == "dataset":
        realised = pl.head["counts"]
    else:
        realised = {g: row["count"] for g, row in pl.head["groups"].items()}
    for g, w in zip(names, expected, strict=True):
        # Within one of n·w per cell: a group spread over three datasets may be 3 off.
        assert abs(realised[g] - n * w) <= 3, (g, realised[g], n * w)
    assert sum(realised.values()) == n


def test_quality_weighted_groups_weigh_by_their_success_rate() -> None:
    pool = _pool("a", ["r1"] * 10 + ["r2"] * 10)
    pool.outcomes = np.array([1] * 10 + [1, 0] * 5, dtype=np.int8)
    pl, _ = plan([pool], MixParams(strategy="quality-weighted", n=300, group_by="robot_id"))
    assert {g: row["count"] for g, row in pl.head["groups"].items()} == {"r1": 200, "r2": 100}
    assert any("success rate only" in w for w in pl.head["warnings"])


def test_a_weight_set_over_groups_and_what_unlisted_groups_get() -> None:
    names, sizes = ["a", "b", "c"], np.array([10.0, 10.0, 80.0])
    w, notes = groups.from_set(names, sizes, {"a": 1.0, "b": 3.0}, "zero")
    assert w.tolist() == [0.25, 0.75, 0.0] and "missing=zero" in notes[0]
    w, _ = groups.from_set(names, sizes, {"a": 1.0, "b": 3.0}, "uniform")
    assert w.tolist() == pytest.approx([2 / 3 * 0.25, 2 / 3 * 0.75, 1 / 3])
    w, _ = groups.from_set(names, sizes, {"a": 1.0, "b": 3.0}, "proportional")
    assert w[2] == pytest.approx(0.8) and w[:2].sum() == pytest.approx(0.2)
    w, notes = groups.from_set(names, sizes, {"a": 1.0, "ghost": 5.0}, "zero")
    assert w.tolist() == [1.0, 0.0, 0.0] and "ghost" in notes[0]
    with pytest.raises(ValueError, match="no weight to any eligible group"):
        groups.from_set(names, sizes, {"ghost": 1.0}, "zero")


def test_budget_fills_each_cell_up_to_its_size_and_spills_the_rest() -> None:
    # The first cell wants 70 % of a 30-episode budget but holds 5: the rest spills over.
    shares = budget.fill(np.array([0.7, 0.2, 0.1]), np.array([5.0, 50.0, 50.0]), 30.0)
    assert shares.tolist() == pytest.approx([5.0, 25 * 2 / 3, 25 / 3])
    counts = budget.episode_counts(shares, np.array([5, 50, 50]))
    assert counts.sum() == 30 and counts[0] == 5
    assert budget.fill(np.array([0.5, 0.5]), np.array([3.0, 4.0]), 100.0).tolist() == [3.0, 4.0]
    rng = np.random.default_rng(0)
    taken = budget.step_prefix(np.array([5.0, 5.0, 5.0, 5.0]), 12.0, rng)
    assert taken.size == 2 and len(set(taken.tolist())) == 2


def test_the_remix_rtx_weights_are_realised_exactly() -> None:
    pools = [_pool(name, ["x"] * 3) for name in REMIX["remix"]]
    stored = REMIX["remix"]
    n = 10_000
    pl, _ = plan(pools, MixParams(strategy="weights", n=n, weight_set="remix-rtx",
                                  weight_set_version=1), stored)  # fmt: skip
    total = sum(stored.values())
    for name, w in stored.items():
        assert abs(pl.head["counts"][name] - n * w / total) < 1, name
    assert pl.head["n"] == n


# ---- through the API ----------------------------------------------------------------------


def _robots(live: Live, api: httpx.Client) -> dict[str, list[str]]:
    """Three robots over two datasets, with an operator and a `scene` metadata key."""
    ids: dict[str, list[str]] = {}
    spec = [("a", "r1", 6), ("a", "r2", 2), ("b", "r1", 2), ("b", "r3", 4)]
    k = 0
    for dataset, robot, count in spec:
        for _ in range(count):
            scene = "kitchen" if k % 2 else "lab"
            meta: dict[str, str] = {"dataset": dataset, "robot_id": robot, "scene": scene}
            if k % 3:
                meta["operator"] = f"op{k % 3}"
            eid = upload(api, smooth(30 + k % 5, seed=k), **meta)  # type: ignore[arg-type]
            ids.setdefault(robot, []).append(eid)
            k += 1
    live.drain()
    return ids


def _groups_of(m: dict[str, Any], api: httpx.Client, key: str) -> Counter[str]:
    out: Counter[str] = Counter()
    cache: dict[str, str] = {}
    for e in m["entries"]:
        if e["episode_id"] not in cache:
            ep = api.get(f"/episodes/{e['episode_id']}").json()
            value = ep.get(key) if key in ep else ep["extra"].get(key, "")
            cache[e["episode_id"]] = value or ""
        out[cache[e["episode_id"]]] += 1
    return out


def test_group_by_labels_and_metadata_keys(live: Live, api: httpx.Client) -> None:
    _robots(live, api)
    m = api.get("/mix", params={"strategy": "uniform", "group_by": "robot_id", "n": 90}).json()
    assert m["params"]["group_by"] == "robot_id"
    assert {g: row["count"] for g, row in m["groups"].items()} == {"r1": 30, "r2": 30, "r3": 30}
    assert _groups_of(m, api, "robot_id") == Counter({"r1": 30, "r2": 30, "r3": 30})
    split = m["groups"]["r1"]["datasets"]  # r1's 30 over a and b by their eligible episodes
    assert split["a"] + split["b"] == 30 and split["a"] > 2 * split["b"]
    assert m["datasets"]["a"]["groups"]["r2"] == 30
    scene = api.get("/mix", params={"strategy": "uniform", "group_by": "scene", "n": 40}).json()
    assert {g: row["count"] for g, row in scene["groups"].items()} == {"kitchen": 20, "lab": 20}
    assert _groups_of(scene, api, "scene") == Counter({"kitchen": 20, "lab": 20})
    ops = api.get("/mix", params={"strategy": "proportional", "group_by": "operator", "n": 14})
    table = ops.json()["groups"]
    assert set(table) == {"", "op1", "op2"}  # no operator: the group ""
    assert sum(row["count"] for row in table.values()) == 14
    # quality-weighted groups: by their success rate (diversity is measured per dataset).
    quality = api.get("/mix", params={"strategy": "quality-weighted", "group_by": "robot_id",
                                      "n": 30}).json()  # fmt: skip
    assert sum(row["count"] for row in quality["groups"].values()) == 30
    assert any("success rate only" in w for w in quality["warnings"])
    temp = api.get("/mix", params={"T": "2", "group_by": "embodiment", "n": 10}).json()
    assert set(temp["groups"]) == {""}
    for bad in (
        {"group_by": "robot id"},
        {"group_by": "robot_id", "strategy": "task-balanced"},
        {"strategy": "weights"},
        {"weight_set": "x"},
        {"budget": "0"},
        {"budget": "0.5", "budget_steps": "10"},
        {"budget": "0.5", "max_epochs": "2"},
    ):
        r = api.get("/mix", params=bad)
        assert r.status_code == 422, (bad, r.text)


def test_weight_sets_are_versioned_and_old_manifests_stay(live: Live, api: httpx.Client) -> None:
    for k, name in enumerate(("bridge", "kuka", "toto")):
        for i in range(2):
            # Distinct seeds: equal bytes would be one episode (str hash() varies per process).
            upload(api, smooth(30, seed=10 * k + i), dataset=name)
    live.drain()
    body = {"weights": {"bridge": 2, "kuka": 1, "toto": 1}, "source": "hand-set", "notes": "v1"}
    v1 = api.put("/weight-sets/rtx", json=body)
    assert v1.status_code == 201 and v1.json()["version"] == 1
    assert v1.json()["normalized"] == {"bridge": 0.5, "kuka": 0.25, "toto": 0.25}
    params: dict[str, Any] = {"strategy": "weights", "weight_set": "rtx", "n": 100}
    first = api.post("/mixes", params=params)
    head = first.json()
    assert head["counts"] == {"bridge": 50, "kuka": 25, "toto": 25}
    assert head["params"]["weight_set_version"] == 1
    api.put("/weight-sets/rtx", json={**body, "weights": {"bridge": 1, "kuka": 1}, "notes": "v2"})
    latest = api.get("/mix", params=params).json()
    assert latest["counts"] == {"bridge": 50, "kuka": 50, "toto": 0}  # missing=zero
    assert latest["params"]["weight_set_version"] == 2 and latest["id"] != head["id"]
    assert any("missing=zero" in w for w in latest["warnings"])
    filled = api.get("/mix", params={**params, "missing": "uniform"}).json()
    # toto, unlisted, gets its uniform third; bridge and kuka share the rest as v2 says.
    assert filled["counts"] == {"bridge": 34, "kuka": 33, "toto": 33}
    pinned = api.get("/mix", params={**params, "weight_set_version": 1}).json()
    assert pinned["counts"] == head["counts"] and pinned["id"] == head["id"]
    assert api.get(f"/mixes/{head['id']}").content == first.content  # stored: unchanged
    assert [v["notes"] for v in api.get("/weight-sets/rtx/versions").json()] == ["v1", "v2"]
    assert api.get("/weight-sets/rtx", params={"version": 1}).json()["weights"]["toto"] == 1
    assert [s["version"] for s in api.get("/weight-sets").json()] == [2]
    assert api.get("/mix", params={**params, "weight_set": "nope"}).status_code == 404
    huge = str(10**30)  # beyond any integer column: a 422, not a driver overflow
    assert api.get("/weight-sets/rtx", params={"version": huge}).status_code == 422
    assert api.get("/mix", params={**params, "weight_set_version": huge}).status_code == 422
    assert api.get(f"/weight-sets/rtx/learn/{huge}").status_code == 422
    r = api.get("/mix", params={**params, "group_by": "task"})
    assert r.status_code == 422 and "over dataset" in r.text
    bad: dict[str, Any]
    for bad in (
        {"weights": {}},
        {"weights": {"a": -1}},
        {"weights": {"a": 0}},
        {"weights": {"a": 1}, "group_by": "no spaces"},
        {"weights": {"a": 1}, "colour": "red"},
        {"weights": {"a": 1e308, "b": 1e308}},
        {"weights": {"a\u0000": 1}},
    ):
        assert api.put("/weight-sets/bad", json=bad).status_code == 422, bad
    trainer = live.client(live.key("trainer"))
    assert trainer.put("/weight-sets/rtx", json=body).status_code == 403


def test_budgets_cap_each_group_and_spill_over(live: Live, api: httpx.Client) -> None:
    for name, count in (("small", 2), ("large", 18)):
        for i in range(count):
            upload(api, smooth(20 + 10 * (i % 3), seed=i + count), dataset=name)
    live.drain()
    api.put("/weight-sets/skew", json={"weights": {"small": 9, "large": 1}})
    params = {"strategy": "weights", "weight_set": "skew", "budget": "0.5"}
    m = api.get("/mix", params=params).json()
    # Half the eligible episodes: small wants 90 % of them but has 2; the rest go to large.
    eligible = m["datasets"]["small"]["eligible"] + m["datasets"]["large"]["eligible"]
    assert m["datasets"]["small"]["eligible"] == 2 and eligible >= 16
    assert m["counts"] == {"small": 2, "large": round(eligible / 2) - 2}
    assert m["n"] == round(eligible / 2) and m["budget"]["eligible"] == eligible
    assert m["budget"]["fraction"] == pytest.approx(0.5, abs=0.5 / eligible)
    assert m["budget"]["unit"] == "episodes"
    assert m["budget"]["per_group"]["small"] == {"taken": 2, "eligible": 2, "fraction": 1.0}
    large = m["budget"]["per_group"]["large"]
    assert large["fraction"] == large["taken"] / large["eligible"] < 0.5
    ids = [e["episode_id"] for e in m["entries"]]
    assert len(ids) == len(set(ids))  # each episode at most once
    steps = api.get("/mix", params={"strategy": "proportional", "budget_steps": 200}).json()
    assert steps["budget"]["unit"] == "steps" and steps["budget"]["taken"] <= 200
    assert steps["budget"]["taken"] > 120  # most of it: episodes are 20-40 steps
    again = api.get("/mix", params={"strategy": "proportional", "budget_steps": 200}).json()
    assert again["entries"] == steps["entries"]  # reproducible
    grouped = api.get(
        "/mix", params={"strategy": "uniform", "budget": "0.2", "size_by": "steps"}
    ).json()
    assert grouped["budget"]["unit"] == "steps" and grouped["budget"]["fraction"] <= 0.2


# ---- learned weights ----------------------------------------------------------------------


def _bc_episodes(
    rng: np.random.Generator, mapping: np.ndarray, noise: float, n: int = 5
) -> list[Any]:
    from service.weightsets.learn import GroupData

    out = []
    for _ in range(n):
        state = rng.normal(size=(80, mapping.shape[0]))
        out.append(GroupData(state, state @ mapping + rng.normal(0, noise, (80, 3))))
    return out


def test_the_learner_upweights_what_the_shared_proxy_finds_hard_not_noise() -> None:
    from service.weightsets.learn import learn

    rng = np.random.default_rng(0)
    common, odd = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    data = {
        "a": _bc_episodes(rng, common, 0.05),
        "b": _bc_episodes(rng, common, 0.05),
        "odd": _bc_episodes(rng, odd, 0.05),  # behaves unlike the others: hard to share
        "noisy": _bc_episodes(rng, common, 2.0),  # noise no policy can fit: not "hard"
    }
    r = learn(data, steps=50, seed=1)
    assert r.weights["odd"] > 0.25 > r.weights["noisy"]
    assert r.weights["odd"] == max(r.weights.values())
    assert r.weights["noisy"] == min(r.weights.values())
    assert r.reference_loss["noisy"] > 100 * r.reference_loss["odd"]  # the noise is there
    assert sum(r.weights.values()) == pytest.approx(1.0)
    assert learn(data, steps=50, seed=1).weights == r.weights  # reproducible
    with pytest.raises(ValueError, match="at least two groups"):
        learn({"a": data["a"]})


def test_weights_learned_as_a_job_become_a_version_with_provenance(
    live: Live, api: httpx.Client
) -> None:
    import io

    from service.mcapio.write import write_episode
    from tests.factory import OCTET

    rng = np.random.default_rng(3)
    common, odd = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    for name, mapping, noise in (("a", common, 0.05), ("b", common, 0.05), ("odd", odd, 0.05),
                                 ("noisy", common, 2.0)):  # fmt: skip
        for i in range(4):
            state = np.cumsum(rng.normal(0, 0.1, (60, 4)), axis=0)
            actions = state @ mapping + rng.normal(0, noise, (60, 3))
            buf = io.BytesIO()
            write_episode(buf, actions=actions, observations=state,
                          metadata={"dataset": name, "task": "reach the target",
                                    "success": "true", "session": f"s{i % 2}"})  # fmt: skip
            assert api.post("/episodes", content=buf.getvalue(), headers=OCTET).status_code == 202
    live.drain()
    job = api.post("/weight-sets/learned/learn", json={"steps": 40, "seed": 7})
    assert job.status_code == 202, job.text
    assert job.json()["state"] == "queued"
    assert live.drain() == 1
    done = api.get(job.json()["links"]["self"]).json()
    assert done["state"] == "done", done
    assert done["result"] == {"weight_set": "learned", "version": 1}
    ws = api.get("/weight-sets/learned").json()
    assert ws["source"] == "learned by Winnow's CPU proxy" and ws["group_by"] == "dataset"
    assert ws["provenance"]["seed"] == 7 and ws["provenance"]["steps"] == 40
    assert set(ws["provenance"]["episodes"]) == {"a", "b", "odd", "noisy"}
    w = ws["normalized"]
    assert w["odd"] == max(w.values()) and w["noisy"] == min(w.values())
    m = api.get("/mix", params={"strategy": "weights", "weight_set": "learned", "n": 1000}).json()
    assert all(abs(m["counts"][g] - 1000 * w[g]) < 1 for g in w)
    # The same request again: the same weights, as the next version.
    again = api.post("/weight-sets/learned/learn", json={"steps": 40, "seed": 7}).json()
    live.drain()
    assert api.get(again["links"]["self"]).json()["result"]["version"] == 2
    assert api.get("/weight-sets/learned").json()["weights"] == ws["weights"]
    # Any grouping: by a metadata key, over two datasets only.
    by_session = api.post(
        "/weight-sets/sessions/learn",
        json={"group_by": "session", "datasets": ["a", "odd"], "steps": 10},
    ).json()
    live.drain()
    assert api.get(by_session["links"]["self"]).json()["state"] == "done"
    assert set(api.get("/weight-sets/sessions").json()["weights"]) == {"s0", "s1"}
    # One group cannot be weighed: the job fails, saying why, and is not retried.
    one = api.post("/weight-sets/one/learn", json={"datasets": ["a"]}).json()
    live.drain()
    failed = api.get(one["links"]["self"]).json()
    assert failed["state"] == "failed" and "at least two groups" in failed["error"]
    assert failed["attempts"] == 1
    assert api.get("/weight-sets/one/learn/999999").status_code == 404
    assert api.post("/weight-sets/x/learn", json={"steps": 0}).status_code == 422
