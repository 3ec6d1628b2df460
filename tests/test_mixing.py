"""`/mix` and stored manifests against the real service."""

from __future__ import annotations

import json
from typing import Any

import httpx
import pytest
from winnow_client import WinnowClient, columnar

from tests.conftest import ADMIN_KEY, Live
from tests.factory import populate_mix, smooth, upload


def test_mix_exact_reproducible_and_flag_aware(live: Live, api: httpx.Client) -> None:
    ids = populate_mix(live, api)
    r = api.get("/mix", params={"T": "0.5", "n": 50, "seed": 7})
    assert r.status_code == 200, r.text
    m = r.json()
    assert m["n"] == 50 and len(m["entries"]) == 50 and sum(m["counts"].values()) == 50
    assert m["weights"]["big"] > m["weights"]["mid"] > m["weights"]["tiny"]  # T < 1 sharpens
    assert any("concentrates" in w for w in m["warnings"])
    assert m["datasets"]["mid"]["excluded"].get("nan_or_inf") == 1
    assert ids["bad"][0] not in {e["episode_id"] for e in m["entries"]}
    again = api.get("/mix", params={"T": "0.5", "n": 50, "seed": 7})
    assert again.content == r.content
    other = api.get("/mix", params={"T": "0.5", "n": 50, "seed": 8}).json()
    assert other["entries"] != m["entries"] and other["counts"] == m["counts"]
    e = m["entries"][0]
    assert set(e) == {"episode_id", "dataset", "task", "mcap_url", "sha256"}
    assert e["mcap_url"] == f"/episodes/{e['episode_id']}/mcap"
    norm = m["normalization"]["big"]
    assert norm["dims"] == 3 and norm["episodes"] == len(
        {e["episode_id"] for e in m["entries"] if e["dataset"] == "big"}
    )
    assert all(d["min"] <= d["q01"] <= d["mean"] <= d["q99"] <= d["max"] for d in norm["per_dim"])
    assert "normalization" not in api.get("/mix", params={"n": 5, "stats": "false"}).json()
    tolerant = api.get("/mix", params={"n": 10, "tolerate": "nan_or_inf"}).json()
    assert tolerant["datasets"]["mid"]["eligible"] == m["datasets"]["mid"]["eligible"] + 1


def test_small_dataset_cycles_and_repeat_cap(live: Live, api: httpx.Client) -> None:
    populate_mix(live, api)
    uniform = api.get("/mix", params={"strategy": "uniform", "n": 30}).json()
    tiny = uniform["datasets"]["tiny"]
    assert tiny["count"] == 10 and tiny["repeats"] == 8 and tiny["max_uses"] == 5
    tiny_ids = [e["episode_id"] for e in uniform["entries"] if e["dataset"] == "tiny"]
    assert sorted(set(tiny_ids)) == sorted(set(tiny_ids)) and len(set(tiny_ids)) == 2
    capped = api.get("/mix", params={"strategy": "uniform", "n": 30, "max_epochs": 2}).json()
    assert capped["counts"]["tiny"] == 4 and capped["datasets"]["tiny"]["capped"]
    assert sum(capped["counts"].values()) == 30 and any("capped" in w for w in capped["warnings"])
    r = api.get("/mix", params={"n": 10_000, "max_epochs": 1})
    assert r.status_code == 422 and "exceed" in r.json()["error"]["message"]


def test_strategies_weights_table_and_errors(live: Live, api: httpx.Client) -> None:
    populate_mix(live, api)
    for strategy in ("uniform", "proportional", "task-balanced", "quality-weighted"):
        m = api.get("/mix", params={"strategy": strategy, "n": 20}).json()
        assert m["n"] == 20 and abs(sum(m["weights"].values()) - 1) < 1e-12, strategy
    prop = api.get("/mix", params={"strategy": "proportional", "n": 20}).json()
    eligible = {d: v["eligible"] for d, v in prop["datasets"].items()}
    total = sum(eligible.values())
    assert abs(prop["weights"]["big"] - eligible["big"] / total) < 1e-12
    table = api.get("/mix/weights", params={"T": "0.5,1,inf"}).json()
    assert table["sizes"] == {d: float(k) for d, k in eligible.items()}
    assert table["temperatures"]["inf"]["tiny"] == 1 / 3
    assert abs(table["temperatures"]["1"]["big"] - eligible["big"] / total) < 1e-12
    alpha = api.get("/mix", params={"alpha": 2, "n": 20}).json()["weights"]
    t_half = api.get("/mix", params={"T": "0.5", "n": 20}).json()["weights"]
    assert alpha == t_half
    assert api.get("/mix", params={"T": 1, "alpha": 1}).status_code == 422
    assert api.get("/mix", params={"T": "hot"}).status_code == 422
    assert api.get("/mix", params={"datasets": "ghost"}).status_code == 422
    exported = api.get("/mix", params={"n": 20, "export": "true"}).json()["exports"]
    assert [d for d, _ in exported["octo"]] == ["big", "mid", "tiny"]
    assert sum(len(v) for v in exported["lerobot"].values()) == 20


def test_ndjson_equals_json(live: Live, api: httpx.Client) -> None:
    populate_mix(live, api)
    params: dict[str, Any] = {"T": "2", "n": 25, "seed": 3}
    whole = api.get("/mix", params=params).json()
    lines = api.get("/mix", params={**params, "format": "ndjson"}).text.splitlines()
    head = json.loads(lines[0])
    assert [json.loads(x) for x in lines[1:]] == whole["entries"]
    assert head == {k: v for k, v in whole.items() if k != "entries"}


def test_stored_manifest_is_byte_identical_after_new_uploads(live: Live, api: httpx.Client) -> None:
    populate_mix(live, api)
    created = api.post("/mixes", params={"T": "1", "n": 40, "seed": 1})
    assert created.status_code == 201
    mix_id = created.json()["id"]
    assert created.headers["location"] == f"/mixes/{mix_id}"
    first = api.get(f"/mixes/{mix_id}")
    assert first.content == created.content
    for i in range(3):
        upload(api, smooth(30, seed=500 + i), dataset="tiny")
    live.drain()
    assert api.get(f"/mixes/{mix_id}").content == created.content
    fresh = api.get("/mix", params={"T": "1", "n": 40, "seed": 1}).json()
    assert fresh["id"] != mix_id  # the eligible set changed, so the address did
    assert api.get("/mixes/mix_nope").status_code == 404


def test_columnar_manifest_reads_as_the_json_one(live: Live, api: httpx.Client) -> None:
    populate_mix(live, api)
    cases: list[dict[str, Any]] = [
        {"T": "2", "n": 300, "seed": 4},
        {"strategy": "task-balanced", "n": 31, "trim": "true", "export": "true"},
    ]
    for params in cases:
        whole = api.get("/mix", params=params).json()
        r = api.get("/mix", params={**params, "format": "columnar"})
        assert r.headers["content-type"] == columnar.MEDIA_TYPE
        m = columnar.parse(r.content)
        assert m.to_dict() == whole and dict(m) == whole
        assert m.episode_ids == [e["episode_id"] for e in whole["entries"]]
        assert [m.datasets[i] for i in m.dataset_of] == [e["dataset"] for e in whole["entries"]]
    with WinnowClient(live.url, ADMIN_KEY) as c:
        got = c.mix(T="2", n=300, seed=4)
    assert isinstance(got, columnar.Manifest) and got["entries"] == whole_entries(api)
    for broken in (r.content[:5], b"WMIXCOL2" + r.content[8:], r.content[: len(r.content) // 2]):
        with pytest.raises(columnar.ManifestFormatError):
            columnar.parse(broken)
    bad = api.get("/mix", params={"format": "columnar", "urls": "presigned"})
    assert bad.status_code == 422 and "presigned" in bad.json()["error"]["message"]


def whole_entries(api: httpx.Client) -> list[dict[str, str]]:
    entries: list[dict[str, str]] = api.get("/mix", params={"T": "2", "n": 300, "seed": 4}).json()[
        "entries"
    ]
    return entries


def test_large_manifests_stream_and_json_is_bounded(
    live: Live, api: httpx.Client, monkeypatch: pytest.MonkeyPatch
) -> None:
    from service.mixing import formats
    from service.mixing import service as mixing_service

    populate_mix(live, api)
    params: dict[str, Any] = {"T": "1", "n": 200, "seed": 9, "trim": "true"}
    whole = api.get("/mix", params=params).json()
    # Pretend 200 entries are a lot: above MAX_WHOLE a manifest only streams, in chunks.
    monkeypatch.setattr(mixing_service, "MAX_WHOLE", 150)
    monkeypatch.setattr(formats, "CHUNK", 7)
    streamed = api.get("/mix", params={**params, "format": "columnar"})
    assert streamed.headers.get("transfer-encoding") == "chunked"
    assert columnar.parse(streamed.content).to_dict() == whole
    lines = api.get("/mix", params={**params, "format": "ndjson"}).text.splitlines()
    assert [json.loads(x) for x in lines[1:]] == whole["entries"]
    for r in (
        api.get("/mix", params=params),
        api.get("/mix", params={**params, "format": "ndjson", "export": "true"}),
        api.post("/mixes", params=params),
    ):
        assert r.status_code == 422 and "stream" in r.json()["error"]["message"], r.text
