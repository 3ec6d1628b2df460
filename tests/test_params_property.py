"""Property: no query-parameter value a client can send gets a 5xx (or a non-JSON body).

Hypothesis draws values for every parameter of the mixing, episode and dataset reads from
what typos and scripts really send — NaN, infinities, overflow, negatives, empty lists, NUL
bytes, huge integers — on both backends, over a dataset with scored episodes in it.
"""

from __future__ import annotations

import json
from urllib.parse import quote

import httpx
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.conftest import Live
from tests.factory import episode_bytes

NASTY = st.sampled_from(
    [
        "nan",
        "NaN",
        "-nan",
        "inf",
        "-inf",
        "Infinity",
        "1e309",
        "-1e309",
        "1e-320",
        "1e-300",
        "0",
        "-0",
        "-1",
        "-1e300",
        "1e300",
        "99999999999999999999999999",
        "-99999999999999999999999999",
        "",
        ",",
        ",,",
        " ",
        "\x00",
        "a\x00b",
        "pick",
        "pick,",
        ",pick",
        "nosuch",
        "0.5",
        "2",
        "true",
        "1,2,nan",
        "0,inf",
        "2026-13-45",
        "9999-12-31T23:59:59",
        "é",
        "%",
    ]
)
VALUES = st.one_of(NASTY, st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text())

ENDPOINTS: dict[str, list[str]] = {
    "/mix": [
        "strategy",
        "T",
        "alpha",
        "n",
        "seed",
        "datasets",
        "embodiments",
        "tasks",
        "created_after",
        "created_before",
        "tolerate",
        "exclude",
        "keep_failed_fraction",
        "size_by",
        "max_epochs",
        "allocation",
        "replacement",
        "trim",
        "stats",
        "format",
        "export",
    ],
    "/mix/weights": ["T", "datasets", "tolerate", "size_by"],
    "/episodes": [
        "dataset",
        "status",
        "embodiment",
        "robot_id",
        "task",
        "success",
        "created_after",
        "created_before",
        "flagged",
        "reason",
        "sort",
        "reviewed",
        "sha256",
        "cursor",
        "limit",
    ],
    "/datasets/compare": ["a", "b", "seed"],
    "/datasets/pick/report": ["format"],
    "/flags/reasons": [],
}


def _get(api: httpx.Client, path: str, params: dict[str, str]) -> httpx.Response:
    query = "&".join(f"{k}={quote(v, safe='')}" for k, v in params.items())
    return api.get(f"{path}?{query}" if query else path)


def test_no_query_parameter_value_gets_a_server_error(live: Live, api: httpx.Client) -> None:
    for i in range(3):
        api.post(
            "/episodes",
            content=episode_bytes(40, seed=i),
            headers={"Content-Type": "application/octet-stream"},
        )
    live.drain()
    seen: list[str] = []

    @given(
        path=st.sampled_from(sorted(ENDPOINTS)),
        data=st.data(),
    )
    @settings(
        max_examples=150,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    def run(path: str, data: st.DataObject) -> None:
        names = ENDPOINTS[path]
        chosen = (
            data.draw(st.lists(st.sampled_from(names), unique=True, max_size=4)) if names else []
        )
        params = {name: data.draw(VALUES) for name in chosen}
        r = _get(api, path, params)
        seen.append(path)
        assert r.status_code < 500, (path, params, r.status_code, r.text[:500])
        if r.headers.get("content-type", "").startswith("application/json"):
            json.loads(r.content)  # valid JSON: no NaN or Infinity in the body

    run()
    assert len(set(seen)) == len(ENDPOINTS)


def test_path_segments_with_nul_get_no_server_error(live: Live, api: httpx.Client) -> None:
    for path in (
        "/episodes/a%00b",
        "/datasets/a%00b/report",
        "/datasets/a%00b/config",
        "/mixes/a%00b",
        "/datasets/%00/normalization",
    ):
        r = api.get(path)
        assert r.status_code < 500, (path, r.status_code, r.text[:300])


def test_the_reported_mix_parameters_are_answered(live: Live, api: httpx.Client) -> None:
    for i in range(3):
        api.post(
            "/episodes",
            content=episode_bytes(40 + i, seed=i, metadata={"dataset": f"d{i}", "task": "pick"}),
            headers={"Content-Type": "application/octet-stream"},
        )
    live.drain()
    # T = inf is valid (uniform) and is echoed in a JSON-safe form.
    r = api.get("/mix", params={"T": "inf", "n": 30})
    assert r.status_code == 200, r.text
    assert r.json()["params"]["T"] == "inf"
    assert set(r.json()["counts"].values()) == {10}
    # A temperature so small that 1/T overflows the logits: all weight on the largest.
    r = api.get("/mix", params={"T": "1e-300", "n": 10, "size_by": "steps"})
    assert r.status_code == 200, r.text
    assert r.json()["weights"] == {"d0": 0.0, "d1": 0.0, "d2": 1.0}
    for params in (
        {"alpha": "nan"},
        {"alpha": "inf"},
        {"T": "nan"},
        {"T": "-1"},
        {"datasets": ","},
        {"datasets": " , "},
        {"seed": "-1"},
        {"max_epochs": "inf"},
        {"keep_failed_fraction": "nan"},
    ):
        r = api.get("/mix", params=params)
        assert r.status_code == 422, (params, r.status_code, r.text)
        assert r.json()["error"]["message"]
    r = api.get("/mix/weights", params={"T": "nan"})
    assert r.status_code == 422 and "T" in r.json()["error"]["message"]
    r = api.get("/mix/weights", params={"T": "1e-300,inf"})
    assert r.status_code == 200 and set(r.json()["temperatures"]) == {"1e-300", "inf"}
