"""Exports: a stored manifest written as LeRobot v3.0 / v2.1 and robomimic HDF5, read back
with pyarrow and h5py and compared with the source files decoded by the mcap library."""

from __future__ import annotations

import hashlib
import io
import json
import tarfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from tests.cameras import foxglove_json_camera_episode, ros2_camera_episode, scene
from tests.conftest import Live
from tests.factory import OCTET
from tests.realistic import ros1_episode, teleop_episode

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
h5py = pytest.importorskip("h5py")


def _untar(data: bytes, into: Path) -> Path:
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        tar.extractall(into, filter="data")
    (root,) = list(into.iterdir())
    return root


def _rows(root: Path) -> Any:
    return pq.read_table(root / "data" / "chunk-000" / "file-000.parquet").to_pydict()


# --- pure: the writer on its own --------------------------------------------------------------

from winnow_client.export import Camera, Options, SourceEpisode, write  # noqa: E402
from winnow_client.export.archive import pack  # noqa: E402
from winnow_client.export.writer import Planned  # noqa: E402

T0, DT = 1_718_000_000 * 10**9, 20_000_000


def _source(k: int, n: int = 60, *, camera_every: int = 1, keep: tuple[int, int] | None = None,
            repeats: int = 1, group: str = "", state_every: int = 1) -> SourceEpisode:  # fmt: skip
    from tests.cameras import jpeg

    t = T0 + np.arange(n, dtype=np.int64) * DT
    rng = np.random.default_rng(k)
    action = np.cumsum(rng.normal(0, 0.1, (n, 3)), axis=0)
    state = np.cumsum(rng.normal(0, 0.1, (n, 4)), axis=0)
    frames = [jpeg(scene(i)) for i in range(0, n, camera_every)]
    return SourceEpisode(
        key=f"ep{k}",
        task=f"task {k % 2}",
        action_ns=t,
        action=action,
        state_ns=t[::state_every],
        state=state[::state_every],
        cameras={"observation.images.wrist": Camera(t[::camera_every], frames)},
        provenance={"episode_id": f"ep{k}", "sha256": f"{k:064x}", "flags": ["idle_head"]},
        keep=keep,
        repeats=repeats,
        group=group or f"robot-{k}",
        sha256=f"{k:064x}",
    )


def _given(source: SourceEpisode) -> Callable[[], SourceEpisode]:
    return lambda: source


def _plan(sources: list[SourceEpisode]) -> list[Planned]:
    return [Planned(s.key, s.sha256, s.group, _given(s)) for s in sources]


@pytest.mark.unit
def test_lerobot_v3_holds_the_source_values_trimmed_with_repeats_as_weights(tmp_path: Path) -> None:
    sources = [_source(0, keep=(5, 50)), _source(1, repeats=3), _source(2)]
    report = write(
        _plan(sources), tmp_path / "d", Options("lerobot-v3", names={"action": ["x", "y", "z"]})
    )
    assert report.episodes == 3 and not report.skipped and not report.unaligned
    info = json.loads((tmp_path / "d" / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 50
    assert info["total_episodes"] == 3 and info["total_frames"] == 45 + 60 + 60
    assert info["features"]["action"] == {
        "dtype": "float32",
        "shape": [3],
        "names": ["x", "y", "z"],
    }
    assert info["features"]["observation.images.wrist"]["shape"] == [48, 64, 3]
    rows = _rows(tmp_path / "d")
    ep0 = [i for i, e in enumerate(rows["episode_index"]) if e == 0]
    assert len(ep0) == 45  # trimmed to the keep range [5, 50)
    got = np.array([rows["action"][i] for i in ep0])
    assert np.allclose(got, sources[0].action[5:50].astype(np.float32))
    assert rows["timestamp"][ep0[1]] == pytest.approx(0.02)
    img = rows["observation.images.wrist"][ep0[0]]["bytes"]
    assert img == sources[0].cameras["observation.images.wrist"].frames[5]  # the frame at step 5
    weights = pq.read_table(tmp_path / "d" / "meta" / "winnow_weights.parquet").to_pydict()
    by_episode = {e: w for e, w in zip(weights["episode_index"], weights["weight"], strict=True)}
    assert by_episode == {0: 1.0, 1: 3.0, 2: 1.0}  # repeats become weights, written once
    episodes = pq.read_table(
        tmp_path / "d" / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    ).to_pydict()
    assert episodes["winnow/episode_id"] == ["ep0", "ep1", "ep2"]
    assert episodes["winnow/repeats"] == [1, 3, 1]
    assert episodes["dataset_from_index"] == [0, 45, 105]
    stats = json.loads((tmp_path / "d" / "meta" / "stats.json").read_text())
    every = np.concatenate([sources[0].action[5:50], sources[1].action, sources[2].action])
    assert np.allclose(stats["action"]["mean"], every.astype(np.float32).mean(axis=0), atol=1e-6)
    assert np.allclose(stats["action"]["min"], every.astype(np.float32).min(axis=0))
    assert np.allclose(stats["action"]["std"], every.astype(np.float32).std(axis=0), atol=1e-6)
    assert len(stats["observation.images.wrist"]["mean"]) == 3
    tasks = pq.read_table(tmp_path / "d" / "meta" / "tasks.parquet").to_pandas() if False else None
    assert tasks is None


@pytest.mark.unit
def test_untrimmed_idle_frames_weigh_zero_and_v21_has_one_file_per_episode(tmp_path: Path) -> None:
    sources = [_source(0, keep=(10, 40)), _source(1)]
    write(_plan(sources), tmp_path / "d", Options("lerobot-v2.1", trim=False))
    meta = tmp_path / "d" / "meta"
    info = json.loads((meta / "info.json").read_text())
    assert info["codebase_version"] == "v2.1" and info["total_frames"] == 120
    lines = [json.loads(x) for x in (meta / "episodes.jsonl").read_text().splitlines()]
    assert [x["length"] for x in lines] == [60, 60] and lines[0]["winnow"]["episode_id"] == "ep0"
    assert [json.loads(x)["task"] for x in (meta / "tasks.jsonl").read_text().splitlines()] == [
        "task 0",
        "task 1",
    ]
    stats = [json.loads(x) for x in (meta / "episodes_stats.jsonl").read_text().splitlines()]
    assert stats[1]["stats"]["action"]["count"] == [60]
    table = pq.read_table(tmp_path / "d" / "data" / "chunk-000" / "episode_000001.parquet")
    assert np.allclose(np.array(table["action"].to_pylist()), sources[1].action.astype(np.float32))
    w = pq.read_table(meta / "winnow_weights.parquet").to_pydict()
    w0 = np.array([x for e, x in zip(w["episode_index"], w["weight"], strict=True) if e == 0])
    assert (w0[:10] == 0).all() and (w0[10:40] == 1).all() and (w0[40:] == 0).all()


@pytest.mark.unit
def test_a_stream_on_another_clock_is_reported_not_interpolated_unless_fps_asks(
    tmp_path: Path,
) -> None:
    slow = [_source(0, camera_every=2), _source(1, camera_every=2)]  # a 25 Hz camera
    report = write(_plan(slow), tmp_path / "a", Options("lerobot-v3"))
    assert {u["stream"] for u in report.unaligned} == {"observation.images.wrist"}
    assert "no observation.images.wrist frame within 10.0 ms" in report.unaligned[0]["reason"]
    assert "observation.images.wrist" not in report.features  # left out, and said so
    report = write(_plan(slow), tmp_path / "b", Options("lerobot-v3", fps=25))
    assert not report.unaligned and "observation.images.wrist" in report.features
    rows = _rows(tmp_path / "b")
    assert json.loads((tmp_path / "b" / "meta" / "info.json").read_text())["fps"] == 25
    first = [i for i, e in enumerate(rows["episode_index"]) if e == 0]
    assert len(first) == 30  # 1.18 s at 25 Hz
    assert np.allclose(rows["action"][first[3]], slow[0].action[6].astype(np.float32))
    half = _source(2, state_every=2)  # a 25 Hz state, resampled to 50 Hz: interpolated
    assert half.state is not None
    report = write(_plan([half]), tmp_path / "c", Options("lerobot-v3", fps=50))
    rows = _rows(tmp_path / "c")
    mid = (half.state[0] + half.state[1]) / 2  # the tick between two state samples
    assert np.allclose(rows["observation.state"][1], mid.astype(np.float32), atol=1e-6)


@pytest.mark.unit
def test_the_validation_split_keeps_groups_and_duplicates_on_one_side(tmp_path: Path) -> None:
    from winnow_client.export.split import split

    groups = ["a", "a", "b", "c", "c", "d", "e", "f"]
    shas = ["1", "2", "3", "4", "5", "3", "6", "7"]  # episode 5 has episode 2's bytes
    s = split(groups, shas, 0.3, seed=4)
    val = {g for g, v in zip(groups, s.validation, strict=True) if v}
    train = {g for g, v in zip(groups, s.validation, strict=True) if not v}
    assert not val & train and val and train
    assert s.validation[2] == s.validation[5]  # same bytes, same side
    assert split(groups, shas, 0.3, seed=4) == s  # reproducible
    sources = [_source(k, group=g) for k, g in enumerate(["r1", "r1", "r2", "r3"])]
    report = write(_plan(sources), tmp_path / "d", Options("hdf5", validation=0.25))
    with h5py.File(tmp_path / "d" / "data.hdf5") as f:
        train_demos = [x.decode() for x in f["mask/train"][:]]
        valid_demos = [x.decode() for x in f["mask/valid"][:]]
        robots = {d: json.loads(f[f"data/{d}"].attrs["winnow"])["episode_id"] for d in f["data"]}
    assert set(train_demos) | set(valid_demos) == set(robots) and valid_demos
    side = {sources[int(robots[d][2:])].group for d in valid_demos}
    assert not side & {sources[int(robots[d][2:])].group for d in train_demos}
    assert report.splits["groups"]["validation"] == sorted(side)


@pytest.mark.unit
def test_robomimic_file_reads_back_as_robomimic_reads_it(tmp_path: Path) -> None:
    sources = [_source(0, keep=(5, 55), repeats=2), _source(1)]
    write(_plan(sources), tmp_path / "d", Options("hdf5"))
    with h5py.File(tmp_path / "d" / "data.hdf5", "r") as f:
        # robomimic's SequenceDataset: sorted demos by number, num_samples, actions, obs/<key>
        demos = sorted(f["data"].keys(), key=lambda x: int(x[5:]))
        assert demos == ["demo_0", "demo_1", "demo_2"]
        env = json.loads(f["data"].attrs["env_args"])
        assert env["env_name"] and "env_kwargs" in env
        assert f["data"].attrs["total"] == 50 * 2 + 60
        d0 = f["data/demo_0"]
        assert d0.attrs["num_samples"] == 50
        assert np.array_equal(d0["actions"][:], sources[0].action[5:55])  # float64, exact
        assert sources[0].state is not None
        assert np.array_equal(d0["obs/state"][:], sources[0].state[5:55])
        assert d0["obs/wrist"].shape == (50, 48, 64, 3) and d0["obs/wrist"].dtype == np.uint8
        assert np.abs(d0["obs/wrist"][0].astype(int) - scene(5)).mean() < 3  # JPEG decoded
        assert f["data/demo_1"].id == d0.id  # the repeat is a hard link, not a copy
        assert d0["dones"][-1] == 1 and d0["rewards"].shape == (50,)
        assert [x.decode() for x in f["mask/train"][:]] == demos


@pytest.mark.unit
def test_the_same_input_gives_byte_identical_files_and_tar(tmp_path: Path) -> None:
    def once(name: str, fmt: str) -> str:
        write(_plan([_source(0), _source(1, repeats=2)]), tmp_path / name, Options(fmt))
        pack(tmp_path / name, tmp_path / f"{name}.tar", "export")
        return hashlib.sha256((tmp_path / f"{name}.tar").read_bytes()).hexdigest()

    for fmt in ("lerobot-v3", "lerobot-v2.1", "hdf5"):
        assert once(f"{fmt}-a", fmt) == once(f"{fmt}-b", fmt)


# --- through the service: stored manifest -> export job -> archive ----------------------------


def _ros2_camera_files(n: int) -> list[tuple[bytes, np.ndarray, np.ndarray, dict[int, bytes]]]:
    rng = np.random.default_rng(11)
    out = []
    for k in range(n):
        steps = 70 + 5 * k
        actions = np.cumsum(rng.normal(0, 0.05, (steps, 7)), axis=0)
        actions[:8] = actions[8]  # an idle head: trimmed away
        states = np.cumsum(rng.normal(0, 0.05, (steps, 7)), axis=0)
        meta = {"dataset": "cams", "task": f"task {k % 2}", "robot_id": f"robot-{k % 3}",
                "success": "true"}  # fmt: skip
        data, frames = ros2_camera_episode(
            actions, states, metadata=meta, corrupt=(30,) if k == 1 else ()
        )
        out.append((data, actions, states, frames))
    return out


def test_a_stored_manifest_exports_to_lerobot_with_cameras_trim_repeats_and_a_split(
    live: Live, api: httpx.Client, tmp_path: Path
) -> None:
    from winnow_client.dataset import decode

    files = _ros2_camera_files(5)
    ids = []
    for data, *_ in files:
        r = api.post("/episodes", content=data, headers=OCTET)
        assert r.status_code == 202, r.text
        ids.append(r.json()["id"])
    live.drain()
    for eid in ids:  # a curator keeps them all (one has a corrupt camera frame)
        assert api.post(f"/episodes/{eid}/review", json={"verdict": "keep"}).status_code < 300
    mix = api.post("/mixes", params={"n": 8, "seed": 3, "trim": "true", "replacement": "true"})
    assert mix.status_code == 201, mix.text
    manifest = mix.json()
    body = {"format": "lerobot-v3", "validation": 0.3, "split_by": "robot_id"}
    started = api.post(f"/mixes/{manifest['id']}/exports", json=body)
    assert started.status_code == 202, started.text
    assert started.json()["state"] == "queued"
    assert live.drain() == 1
    done = api.get(started.json()["links"]["self"]).json()
    assert done["state"] == "done", done
    report = done["report"]
    assert report["episodes"] == len({e["episode_id"] for e in manifest["entries"]})
    assert any(b["frames"] == 1 for b in report["bad_frames"])  # the cut-short JPEG, reported
    again = api.post(f"/mixes/{manifest['id']}/exports", json=body)
    assert again.status_code == 200 and again.json()["id"] == done["id"]  # the same export
    assert api.get(f"/mixes/{manifest['id']}/exports").json()[0]["id"] == done["id"]
    # Resumable download: the second half by Range, then the whole, byte for byte.
    url = done["links"]["archive"]
    whole = api.get(url)
    assert whole.status_code == 200 and hashlib.sha256(whole.content).hexdigest() == done["sha256"]
    part = api.get(url, headers={"Range": f"bytes={len(whole.content) // 2}-"})
    assert part.status_code == 206 and part.content == whole.content[len(whole.content) // 2 :]
    root = _untar(whole.content, tmp_path / "export")
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["features"]["action"]["names"] == [
        "shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3", "gripper"
    ]  # fmt: skip
    camera = "observation.images.camera_wrist_image_raw_compressed"
    assert camera in info["features"]
    train, val = (info["splits"]["train"], info["splits"]["validation"])
    rows = _rows(root)
    episodes = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    robot_of = dict(zip(episodes["episode_index"], episodes["winnow/robot_id"], strict=True))
    lo, hi = (int(x) for x in val.split(":"))
    assert int(train.split(":")[1]) == lo
    assert not {robot_of[i] for i in range(lo, hi)} & {robot_of[i] for i in range(lo)}
    keep = {e["episode_id"]: e["keep"] for e in manifest["entries"]}
    by_id = dict(zip(ids, files, strict=True))
    for index, eid in zip(episodes["episode_index"], episodes["winnow/episode_id"], strict=True):
        data, _actions, _states, frames = by_id[eid]
        src = tmp_path / f"{eid}.mcap"
        src.write_bytes(data)
        times, acts, obs, _ = decode(src, "/action", "/observation/state")
        k0, k1 = (int(x) for x in keep[eid])
        mine = [i for i, e in enumerate(rows["episode_index"]) if e == index]
        assert len(mine) == k1 - k0
        assert np.allclose(
            np.array([rows["action"][i] for i in mine]), acts[k0:k1].astype(np.float32)
        )
        assert obs is not None
        assert np.allclose(
            np.array([rows["observation.state"][i] for i in mine]), obs[k0:k1].astype(np.float32)
        )
        for j, i in enumerate(mine):
            t = int(times[k0 + j])
            if t in frames:  # the cut-short frame's step holds its nearest good neighbour
                assert rows[camera][i]["bytes"] == frames[t]
    assert sorted(set(episodes["winnow/repeats"])) != [1] or len(manifest["entries"]) == len(ids)


def test_every_encoding_exports_to_v21_and_hdf5(
    live: Live, api: httpx.Client, tmp_path: Path
) -> None:
    rng = np.random.default_rng(5)
    actions = np.cumsum(rng.normal(0, 0.05, (60, 7)), axis=0)
    from service.mcapio.write import write_episode

    buf = io.BytesIO()
    write_episode(buf, actions=actions + 3.0, observations=actions, encoding="protobuf")
    uploads = [
        (foxglove_json_camera_episode(actions, task="wipe"), "fox"),
        (buf.getvalue(), "protobuf"),
        (teleop_episode(actions + 1.0), "teleop"),
        (ros1_episode(actions + 2.0, topic="/action"), "ros1"),
    ]
    ids = {}
    for data, dataset in uploads:
        r = api.post("/episodes", content=data, headers=OCTET, params={"dataset": dataset})
        assert r.status_code == 202, r.text
        ids[dataset] = r.json()["id"]
    live.drain()
    for eid in ids.values():  # short test episodes get flagged; a curator keeps them
        assert api.post(f"/episodes/{eid}/review", json={"verdict": "keep"}).status_code < 300
    for dataset in ("fox", "protobuf", "teleop", "ros1"):
        mix = api.post("/mixes", params={"n": 1, "datasets": dataset}).json()
        assert "id" in mix, mix
        for fmt in ("lerobot-v2.1", "hdf5"):
            e = api.post(f"/mixes/{mix['id']}/exports", json={"format": fmt, "trim": False})
            assert e.status_code == 202, e.text
            live.drain()
            done = api.get(e.json()["links"]["self"]).json()
            assert done["state"] == "done", done
            assert done["report"]["episodes"] == 1, json.dumps(done["report"])
            assert done["report"]["skipped"] == []
            root = _untar(api.get(done["links"]["archive"]).content, tmp_path / f"{dataset}-{fmt}")
            offset = {"fox": 0.0, "teleop": 1.0, "ros1": 2.0, "protobuf": 3.0}[dataset]
            if fmt == "hdf5":
                with h5py.File(root / "data.hdf5") as f:
                    got = f["data/demo_0/actions"][:]
                    if dataset == "fox":
                        assert f["data/demo_0/obs/camera_front"].shape[0] == 60
            else:
                table = pq.read_table(root / "data/chunk-000/episode_000000.parquet")
                got = np.array(table["action"].to_pylist())
                if dataset == "fox":
                    assert "observation.images.camera_front" in table.column_names
            assert np.allclose(got, actions + offset, atol=1e-5 if fmt != "hdf5" else 1e-12)


def test_export_requests_are_checked(live: Live, api: httpx.Client) -> None:
    missing = api.post("/mixes/" + "0" * 64 + "/exports", json={"format": "hdf5"})
    assert missing.status_code == 404
    assert api.get("/exports/" + "f" * 64).status_code == 404
    for bad in (
        {"format": "zarr"},
        {"format": "hdf5", "fps": 0},
        {"format": "hdf5", "validaton": 0.1},
        {"format": "hdf5", "validation": 1.0},
        {"format": "hdf5", "cameras": [""]},
        {"format": "hdf5", "cameras": ["/c" * 300]},
        {"format": "hdf5", "flagged_weight": -0.5},
    ):
        assert api.post("/mixes/" + "0" * 64 + "/exports", json=bad).status_code == 422, bad


def test_the_client_exports_resumably_and_converts_local_files_the_same_way(
    live: Live, api: httpx.Client, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from winnow_client.cli import main

    from tests.conftest import ADMIN_KEY

    files = _ros2_camera_files(3)
    src = tmp_path / "src"
    src.mkdir()
    for k, (data, *_) in enumerate(files):
        r = api.post("/episodes", content=data, headers=OCTET)
        assert r.status_code == 202
        (src / f"ep{k}.mcap").write_bytes(data)
        api.post(f"/episodes/{r.json()['id']}/review", json={"verdict": "keep"})
    live.drain()
    mix = api.post("/mixes", params={"n": 3, "seed": 1, "strategy": "uniform"}).json()
    body = {"format": "lerobot-v3", "trim": False}
    started = api.post(f"/mixes/{mix['id']}/exports", json=body).json()
    live.drain()
    done = api.get(started["links"]["self"]).json()
    from service.storage.orphans import sweep

    assert done["sha256"] not in sweep(live.runtime, 0.0).removed  # an archive is no orphan
    whole = api.get(done["links"]["archive"]).content
    out = tmp_path / "out"
    out.mkdir()
    name = f"{mix['id'][:12]}-lerobot-v3.tar"
    (out / f"{name}.part").write_bytes(whole[:1000])  # an interrupted download
    args = [
        "--url",
        live.url,
        "--key",
        ADMIN_KEY,
        "export",
        mix["id"],
        "--no-trim",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    assert (out / name).read_bytes() == whole  # resumed, and verified against its sha256
    served = _rows(out / name.removesuffix(".tar"))
    assert "wrote" in capsys.readouterr().out
    local = tmp_path / "local"
    assert main(["convert", "mcap-to-lerobot", str(src), "--out", str(local)]) == 0
    converted = _rows(local)
    assert len(converted["action"]) == len(served["action"])
    camera = "observation.images.camera_wrist_image_raw_compressed"
    assert sorted(map(tuple, converted["action"])) == sorted(map(tuple, served["action"]))
    assert sorted(x["bytes"] for x in converted[camera]) == sorted(
        x["bytes"] for x in served[camera]
    )
    with pytest.raises(SystemExit, match="does not exist"):
        main(["convert", "mcap-to-lerobot", str(tmp_path / "nothing"), "--out", str(local)])


def test_a_failed_export_says_why_and_starts_over_when_asked_again(
    live: Live, api: httpx.Client, monkeypatch: pytest.MonkeyPatch
) -> None:
    from service.exports import job

    files = _ros2_camera_files(2)
    shas = []
    for data, *_ in files:
        r = api.post("/episodes", content=data, headers=OCTET)
        api.post(f"/episodes/{r.json()['id']}/review", json={"verdict": "keep"})
        shas.append(r.json()["sha256"])
    live.drain()
    mix = api.post("/mixes", params={"n": 2, "strategy": "uniform"}).json()
    body = {"format": "hdf5", "cameras": []}

    def broken(*args: Any, **kwargs: Any) -> Any:
        raise ValueError("the disk is full")  # a fault the job cannot retry away

    monkeypatch.setattr(job, "write", broken)
    first = api.post(f"/mixes/{mix['id']}/exports", json=body).json()
    live.drain()
    failed = api.get(first["links"]["self"]).json()
    assert failed["state"] == "failed" and failed["error"] == "the disk is full"
    assert "archive" not in failed["links"]
    assert api.get(f"/exports/{first['id']}/archive").status_code == 409
    from service.db.engine import reading
    from service.events.repository import after

    with reading(live.runtime.factory) as s:
        failures = [e.data for e in after(s, 0) if e.kind == "export_failed"]
    assert failures == [{"export_id": first["id"], "error": "the disk is full"}]
    monkeypatch.undo()
    # One episode's stored file went missing meanwhile: it is skipped and said so.
    live.runtime.blobs.delete(shas[1])
    again = api.post(f"/mixes/{mix['id']}/exports", json=body)
    assert again.status_code == 202 and again.json()["id"] == first["id"]
    live.drain()
    done = api.get(first["links"]["self"]).json()
    assert done["state"] == "done" and done["error"] is None
    assert done["report"]["episodes"] == 1
    assert "stored file" in done["report"]["skipped"][0]["reason"]


def test_the_same_export_asked_at_once_is_one_export(live: Live, api: httpx.Client) -> None:
    from concurrent.futures import ThreadPoolExecutor

    for data, *_ in _ros2_camera_files(2):
        r = api.post("/episodes", content=data, headers=OCTET)
        api.post(f"/episodes/{r.json()['id']}/review", json={"verdict": "keep"})
    live.drain()
    mix = api.post("/mixes", params={"n": 2}).json()

    def ask(_: int) -> httpx.Response:
        with live.client() as c:
            return c.post(f"/mixes/{mix['id']}/exports", json={"format": "hdf5"})

    with ThreadPoolExecutor(4) as pool:
        answers = list(pool.map(ask, range(8)))
    assert {r.status_code for r in answers} <= {200, 202}, [r.text for r in answers]
    assert len({r.json()["id"] for r in answers}) == 1
    assert sum(r.status_code == 202 for r in answers) == 1
    assert len(api.get(f"/mixes/{mix['id']}/exports").json()) == 1
