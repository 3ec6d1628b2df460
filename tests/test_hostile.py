"""Hostile files end to end: a clear 4xx at upload or a failed episode with its reason, kept for
curators; the worker survives every one; a job past its time limit is stopped and reported;
mutated valid files (hypothesis) never get a 5xx or kill the worker."""

from __future__ import annotations

import os
import random
from pathlib import Path

import httpx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from service.jobs.worker import Worker
from service.scoring.registry import load_scorers
from tests import hostile
from tests.conftest import Live
from tests.factory import episode_bytes, stored_blobs

OCTET = {"Content-Type": "application/octet-stream"}
CORPUS = Path(__file__).parent / "corpus"
SQLITE = pytest.mark.parametrize("settings", ["sqlite"], indirect=True)


@SQLITE
def test_every_hostile_file_is_refused_or_quarantined_with_its_reason(
    live: Live, api: httpx.Client
) -> None:
    outcomes: dict[str, str] = {}
    for case in hostile.corpus():
        r = api.post("/episodes", content=case.data, headers=OCTET)
        if case.expect == "refused":
            assert 400 <= r.status_code < 500, f"{case.name}: {r.status_code} {r.text[:200]}"
            assert case.why in r.json()["error"]["message"], f"{case.name}: {r.text[:300]}"
            outcomes[case.name] = f"{r.status_code} {r.json()['error']['code']}"
            continue
        assert r.status_code == 202, f"{case.name}: {r.status_code} {r.text[:300]}"
        live.drain()  # an exception escaping the worker would fail here
        ep = api.get(f"/episodes/{r.json()['id']}").json()
        if case.expect == "failed":
            assert ep["status"] == "failed", f"{case.name}: {ep['status']}"
            assert case.why.lower() in (ep["error"] or "").lower(), f"{case.name}: {ep['error']}"
        else:
            assert ep["status"] == "scored", f"{case.name}: {ep['status']} {ep['error']}"
        outcomes[case.name] = f"{ep['status']}: {(ep['error'] or '')[:60]}"
    # Quarantined, not lost: the failed ones are listed with their reasons for curators.
    failed = api.get("/episodes", params={"status": "failed", "dataset": "hostile,pick"}).json()
    assert len(failed["items"]) == sum(c.expect == "failed" for c in hostile.corpus())
    assert all(e["error"] for e in failed["items"])
    # Nothing refused left a blob behind: only the accepted episodes' files are stored.
    with live.client() as c:
        kept = {e["sha256"] for e in c.get("/episodes", params={"limit": 1000}).json()["items"]}
    assert {Path(b).name for b in stored_blobs(live)} == kept


@SQLITE
def test_a_job_past_its_time_limit_is_stopped_and_reported(
    live: Live, api: httpx.Client, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from tests.slow_scorer import SLOW

    monkeypatch.setenv("WINNOW_TEST_MARKER", str(tmp_path / "started"))
    eid = api.post("/episodes", content=episode_bytes(30), headers=OCTET).json()["id"]
    quick = live.settings.model_copy(update={"job_timeout_seconds": 1.0})
    worker = Worker(quick, live.runtime.factory, live.runtime.blobs, [*load_scorers(), SLOW])
    assert worker.run(until_empty=True) == 1
    ep = api.get(f"/episodes/{eid}").json()
    assert ep["status"] == "failed" and "time limit" in ep["error"]
    assert (tmp_path / "started").exists()  # it was running, and was stopped


def _mutate(data: bytes, seed: int, flips: int, cut: int | None, junk: int) -> bytes:
    out = bytearray(data)
    rng = random.Random(seed)
    for _ in range(flips):
        out[rng.randrange(len(out))] ^= 1 << rng.randrange(8)
    if cut is not None:
        out = out[: max(0, min(len(out), cut))]
    return bytes(out) + bytes(rng.randrange(256) for _ in range(junk))


VALID = [episode_bytes(30, compression=c, seed=i) for i, c in enumerate(("zstd", "lz4", "none"))]
EXAMPLES = int(os.environ.get("WINNOW_FUZZ_EXAMPLES", "60"))


@SQLITE
def test_mutated_files_never_get_a_5xx_or_kill_the_worker(live: Live, api: httpx.Client) -> None:
    found: list[bytes] = []

    @given(
        base=st.sampled_from(range(len(VALID))),
        seed=st.integers(0, 2**32 - 1),
        flips=st.integers(0, 12),
        cut=st.one_of(st.none(), st.integers(0, 20_000)),
        junk=st.integers(0, 16),
    )
    @settings(
        max_examples=EXAMPLES,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    def check(base: int, seed: int, flips: int, cut: int | None, junk: int) -> None:
        data = _mutate(VALID[base], seed, flips, cut, junk)
        r = api.post("/episodes", content=data, headers=OCTET)
        if r.status_code >= 500:
            found.append(data)
        assert r.status_code < 500, r.text[:300]
        if r.status_code == 202:
            live.drain()
            status = api.get(f"/episodes/{r.json()['id']}").json()["status"]
            assert status in ("scored", "failed")

    try:
        check()
    finally:
        if found:  # keep what broke us as a regression case
            CORPUS.mkdir(exist_ok=True)
            for data in found:
                (CORPUS / f"crash-{abs(hash(data)):x}.mcap").write_bytes(data)


def _regressions() -> list[Path]:
    return sorted(CORPUS.glob("*.mcap")) if CORPUS.is_dir() else []


@SQLITE
@pytest.mark.parametrize("path", _regressions(), ids=lambda p: p.name)
def test_regression_corpus(live: Live, api: httpx.Client, path: Path) -> None:
    r = api.post("/episodes", content=path.read_bytes(), headers=OCTET)
    assert r.status_code < 500, r.text[:300]
    if r.status_code == 202:
        live.drain()
        assert api.get(f"/episodes/{r.json()['id']}").json()["status"] in ("scored", "failed")
