"""What the episode page plots: the pure downsampling and markers, and the endpoint over HTTP."""

from __future__ import annotations

import httpx
import numpy as np

from service.episodes import series
from tests.conftest import Live
from tests.factory import smooth, upload


def test_envelope_keeps_a_one_step_spike_and_every_bucket_extreme() -> None:
    n = 100_000
    t = np.arange(n) / 100.0
    v = np.sin(t)[:, None].repeat(2, axis=1)
    v[54_321, 1] = 50.0
    thin_t, thin_v = series.envelope(t, v, 1000)
    assert thin_t.shape[0] == 1000 and np.all(np.diff(thin_t) >= 0)
    assert thin_v[:, 1].max() == 50.0  # the spike survives 100x thinning
    assert thin_v[:, 0].max() == v[:, 0].max() and thin_v[:, 0].min() == v[:, 0].min()
    short_t, _ = series.envelope(t[:10], v[:10], 1000)
    assert np.array_equal(short_t, t[:10])


def test_envelope_ignores_nan_inside_a_bucket_and_keeps_all_nan_buckets_empty() -> None:
    t = np.arange(40, dtype=float)
    v = np.arange(40, dtype=float)[:, None]
    v[3, 0] = np.nan
    v[20:30, 0] = np.nan
    _, thin = series.envelope(t, v, 8)  # 4 buckets of 10
    assert thin[0, 0] == 0 and thin[1, 0] == 9
    assert np.isnan(thin[4, 0]) and np.isnan(thin[5, 0])


def test_gaps_and_hotspots_are_found_at_full_resolution() -> None:
    t_ns = np.arange(200, dtype=np.int64) * 10_000_000
    t_ns[120:] += 1_000_000_000  # one second of silence after step 119
    assert series.gaps(t_ns) == [(1.19, 2.2)]
    a = np.sin(np.linspace(0, 3, 200))[:, None]
    a[77] += 1.0
    spots = series.hotspots(a, t_ns)
    assert spots and all(0.70 <= s <= 0.85 for s in spots)
    assert series.hotspots(np.zeros((200, 1)), t_ns) == []
    assert series.gaps(np.zeros(5, dtype=np.int64)) == []


def test_series_endpoint_marks_nan_steps_and_downsamples(live: Live, api: httpx.Client) -> None:
    a = smooth(3000, dims=4)
    a[1500, 2] = np.nan
    times = np.arange(3000, dtype=np.int64) * 10_000_000
    times[2000:] += 3_000_000_000
    eid = upload(api, a, obs=smooth(3000, 2, seed=1), times=times)
    live.drain()
    r = api.get(f"/episodes/{eid}/series", params={"points": 500})
    assert r.status_code == 200
    body = r.json()
    act, obs = body["streams"]["action"], body["streams"]["observation"]
    assert act["steps"] == 3000 and act["downsampled"] and len(act["t"]) == 500
    assert len(act["values"]) == 4 and all(len(col) == 500 for col in act["values"])
    assert act["nonfinite"] == [15.0]
    assert act["gaps"] == [[19.99, 23.0]]
    assert obs["steps"] == 3000 and len(obs["values"]) == 2 and obs["hotspots"] == []
    assert body["missing"] == []
    full = api.get(f"/episodes/{eid}/series", params={"points": 20000}).json()
    col = full["streams"]["action"]["values"][2]
    assert not full["streams"]["action"]["downsampled"] and col[1500] is None
    assert api.get(f"/episodes/{eid}/series", params={"points": 5}).status_code == 422
    assert api.get("/episodes/nope/series").status_code == 404
    robot = live.client(live.key("robot"))
    assert robot.get(f"/episodes/{eid}/series").status_code == 403
