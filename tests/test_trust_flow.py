"""Judgments through the real service on real-shaped files: absurd values, relative rules over
the right baseline, time on the streams' own clocks, labels from a recorder's own records, and
a trainer reading exactly what was scored."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from winnow_client import WinnowClient
from winnow_client.dataset import ManifestDataset

from service.episodes.series import hotspots
from tests import realistic
from tests.conftest import ADMIN_KEY, Live
from tests.factory import (
    assert_counter_first,
    reasons,
    smooth,
    updates_by_transaction,
    upload,
)

OCTET = {"Content-Type": "application/octet-stream"}


def test_an_absurd_value_is_flagged_and_breaks_no_response(live: Live, api: httpx.Client) -> None:
    ids = [upload(api, smooth(60 + i, seed=i), dataset="arm") for i in range(12)]
    garbage = smooth(60, seed=99)
    garbage[20:25] = np.finfo(np.float32).max  # an uninitialised float32 buffer
    bad = upload(api, garbage, dataset="arm")
    worse = smooth(61, seed=98)
    worse[30, 0] = 1e300
    worst = upload(api, worse, dataset="arm")
    jerky = smooth(62, seed=97) + np.random.default_rng(5).normal(0, 0.5, (62, 3))
    jerky_id = upload(api, jerky, dataset="arm")
    live.drain()
    for eid in (bad, worst):
        ep = api.get(f"/episodes/{eid}").json()
        flag = reasons(api, eid)["out_of_range"]
        assert flag["threshold"] == 1e6 and "value(s) beyond" in str(flag["detail"])
        assert ep["metrics"]["quality"]["value"] == 0.0
    assert "out_of_range" not in reasons(api, ids[0])
    # The dataset's jerk rule still works: the absurd episodes are outside its baseline.
    assert "jerk_outlier" in reasons(api, jerky_id)
    reads: list[tuple[str, dict[str, Any]]] = [
        ("/mix", {"datasets": "arm", "n": 50}),
        ("/mix", {"datasets": "arm", "n": 50, "tolerate": "out_of_range"}),
        ("/datasets/arm/report", {}),
        ("/datasets/arm/normalization", {}),
        ("/episodes", {"dataset": "arm", "flagged": "true"}),
        (f"/episodes/{worst}", {}),
        ("/datasets/compare", {"a": "arm", "b": "arm"}),
    ]
    for path, params in reads:
        r = api.get(path, params=params)
        assert r.status_code == 200, (path, r.status_code, r.text[:300])
        json.loads(r.content)  # strict JSON: no NaN, no Infinity
    mix = api.get("/mix", params={"datasets": "arm", "n": 50}).json()
    assert mix["datasets"]["arm"]["eligible"] == 12  # the 13 good ones but the jerky one
    page = api.get("/episodes", params={"dataset": "arm", "reason": "out_of_range"}).json()
    assert sorted(e["id"] for e in page["items"]) == sorted([bad, worst])


def test_aborted_uploads_do_not_hide_a_length_outlier(live: Live, api: httpx.Client) -> None:
    rng = np.random.default_rng(3)
    for i, n in enumerate(rng.normal(200, 12, 30).round().astype(int)):
        upload(api, smooth(int(n), seed=i), dataset="len")
    for i in range(20):
        upload(api, smooth(3, seed=100 + i), dataset="len")  # aborted recordings: too_short
    long = upload(api, smooth(330, seed=7), dataset="len")
    live.drain()
    flag = reasons(api, long)["length_outlier"]
    assert flag["relative"] and "baseline" in str(flag["detail"])
    page = api.get("/episodes", params={"dataset": "len", "reason": "length_outlier"}).json()
    assert [e["id"] for e in page["items"]] == [long]
    report = api.get("/datasets/len/report").json()
    assert report["relative"]["baseline_episodes"] == 31  # the aborted 20 are left out
    assert report["relative"]["length_outliers"] == 1
    mix = api.get("/mix", params={"datasets": "len", "n": 10}).json()
    assert mix["datasets"]["len"]["excluded"]["length_outlier"] == 1


def test_episodes_at_a_second_control_rate_are_not_length_outliers(
    live: Live, api: httpx.Client
) -> None:
    """Joint states as `ros2 bag record` writes them: 12 demonstrations of ~8 s at 30 Hz,
    then 2 after a driver update at 60 Hz. By steps those two were 3.7σ out, length
    outliers, and left the mix. Then one at 60 Hz left recording for 20 s: that one is."""
    api.put("/datasets/rates/config", json={"action_topic": "/joint_states"}).raise_for_status()
    rng = np.random.default_rng(5)

    def record(i: int, hz: int, seconds: float) -> str:
        step = int(1e9 / hz)
        data = realistic.ros2_episode(
            [("/joint_states", "sensor_msgs/msg/JointState", smooth(int(seconds * hz), 6, i))],
            metadata={"dataset": "rates", "task": "pick"},
            times=lambda k: realistic.T0 + k * step,
        )
        r = api.post("/episodes", content=data, headers=OCTET)
        assert r.status_code == 202, r.text
        return str(r.json()["id"])

    rates = [(30, float(s)) for s in rng.normal(8, 0.4, 12)] + [(60, 8.1), (60, 7.8)]
    ids = [record(i, hz, seconds) for i, (hz, seconds) in enumerate(rates)]
    live.drain()
    assert not [i for i in ids if "length_outlier" in reasons(api, i)]
    report = api.get("/datasets/rates/report").json()
    assert report["relative"]["length_judged_by"] == "duration"
    long = record(99, 60, 20.0)
    live.drain()
    assert [i for i in [*ids, long] if "length_outlier" in reasons(api, i)] == [long]
    flag = reasons(api, long)["length_outlier"]
    assert flag["detail"].startswith("lasts 20 s (1200 steps), beyond 3σ from the mean")
    assert abs(flag["value"] - 19.983) < 1e-3 and flag["threshold"] < 10  # seconds
    mix = api.get("/mix", params={"datasets": "rates", "n": 10}).json()
    assert mix["datasets"]["rates"]["excluded"] == {"length_outlier": 1}  # the index agrees


def test_a_dropout_and_a_stale_stamp_are_flagged(live: Live, api: httpx.Client) -> None:
    t = np.arange(500, dtype=np.int64) * 20_000_000 + realistic.T0  # 50 Hz
    dropout = np.concatenate([t[:200], t[250:]])
    a = smooth(dropout.size)
    gap = upload(api, a, times=dropout, dataset="clock")
    stale_t = t.copy()
    stale_t[0] = 0  # one message stamped t = 0 before a 2024 recording
    stale = upload(api, smooth(500, seed=3), times=stale_t, dataset="clock")
    live.drain()
    flag = reasons(api, gap)["timing_gap"]
    assert abs(float(flag["value"]) - 1.02) < 1e-6 and abs(float(flag["threshold"]) - 0.2) < 1e-9
    ep = api.get(f"/episodes/{stale}").json()
    assert "clock_jump" in reasons(api, stale)
    assert abs(ep["metrics"]["duration_s"]["value"] - 9.96) < 1e-6  # not 55 years
    assert ep["metrics"]["stray_stamps"]["value"] == 1


def test_messages_logged_twice_or_never_stamped_are_flagged(live: Live, api: httpx.Client) -> None:
    """Real recorders' timing glitches: a ROS 2 bag whose every message was logged twice (two
    subscriptions to one topic), and a converter that never set log_time. Both used to score
    clean, with no rate or a doubled one; a few repeats in a long episode stay unflagged."""
    rows = smooth(300, 6)
    js = "sensor_msgs/msg/JointState"
    meta = {"dataset": "stamps", "task": "pick", "success": "true"}
    api.put("/datasets/stamps/config", json={"action_topic": "/js"}).raise_for_status()

    def post(data: bytes) -> str:
        r = api.post("/episodes", content=data, headers=OCTET)
        assert r.status_code == 202, r.text
        return str(r.json()["id"])

    doubled = post(
        realistic.ros2_episode(
            [("/js", js, np.repeat(rows, 2, axis=0))],
            metadata=meta,
            times=lambda i: realistic.T0 + (i // 2) * realistic.DT,
        )
    )
    unstamped = post(realistic.ros2_episode([("/js", js, rows)], metadata=meta, times=lambda i: 0))
    few = post(
        realistic.ros2_episode(
            [("/js", js, rows)],
            metadata=meta,
            times=lambda i: realistic.T0 + (i - (i in (100, 200))) * realistic.DT,
        )
    )
    live.drain()
    flag = reasons(api, doubled)["duplicate_stamps"]
    assert flag["value"] == 300 / 599 and flag["threshold"] == 0.05
    assert "300 of 600 messages carry the log time of the one before" in flag["detail"]
    flag = reasons(api, unstamped)["duplicate_stamps"]
    assert flag["value"] == 1.0 and "all 300 messages carry one log time" in flag["detail"]
    assert "duplicate_stamps" not in reasons(api, few)
    ep = api.get(f"/episodes/{few}").json()
    assert ep["metrics"]["duplicate_stamps"]["value"] == 2
    # The policy decides the share; out-of-range values are refused with the field named.
    for bad in (-0.1, 1.5, "NaN"):
        r = api.put("/datasets/stamps/policy", json={"max_duplicate_stamp_fraction": bad})
        assert r.status_code == 422 and "max_duplicate_stamp_fraction" in r.text
    r = api.put("/datasets/stamps/policy", json={"max_duplicate_stamp_fraction": 0})
    assert r.status_code == 200, r.text
    live.drain()
    assert reasons(api, few)["duplicate_stamps"]["value"] == 2 / 299
    assert "logged twice" in api.get("/flags/reasons").json()["duplicate_stamps"]


def test_labels_come_from_a_recorders_own_records(live: Live, api: httpx.Client) -> None:
    data = realistic.teleop_episode(np.zeros((200, 7)))
    first = api.post("/episodes", content=data, headers=OCTET, params={"dataset": "teleop"})
    assert first.status_code == 202, first.text
    eid = first.json()["id"]
    live.drain()
    ep = api.get(f"/episodes/{eid}").json()
    assert ep["success"] is None  # no `episode` record: unknown, not dropped records
    assert [r["name"] for r in ep["metadata_records"]] == [
        "recording_metadata",
        "robot_model",
        "final_metadata",
    ]
    # The JSON action's timestamp object is no dimension: 7 zeros, jerk 0, frozen.
    assert ep["metrics"]["dims"]["value"] == 7 and ep["metrics"]["jerk"]["value"] == 0
    assert "frozen_stream" in reasons(api, eid)
    assert ep["decoding"]["action"]["skipped"] == ["timestamp"]
    config = {
        "labels": {
            "success": {"record": "final_metadata", "key": "success"},
            "task": {"record": "recording_metadata", "key": "task_name"},
            "operator": {"record": "recording_metadata", "key": "operator"},
            "embodiment": {"record": "robot_model", "key": "name"},
        }
    }
    r = api.put("/datasets/teleop/config", json=config)
    assert r.status_code == 200 and r.json()["labels"]["success"]["record"] == "final_metadata"
    with updates_by_transaction(live.runtime.factory.kw["bind"]) as seen:
        live.drain()  # the rescore re-derives the labels
    assert_counter_first(seen)  # the labels change after the bump, as every writer's do
    ep = api.get(f"/episodes/{eid}").json()
    assert (ep["success"], ep["task"], ep["operator"], ep["embodiment"]) == (
        True,
        "fold the towel",
        "alice",
        "so100",
    )
    assert ep["extra"]["label_sources"]["success"] == "final_metadata.success"
    # At upload the mapping applies at once; a query parameter still wins.
    failed = realistic.teleop_episode(np.ones((50, 7)), success="False", task="wipe")
    r = api.post("/episodes", content=failed, headers=OCTET, params={"dataset": "teleop"})
    assert r.json()["success"] is False and r.json()["task"] == "wipe"
    other = realistic.teleop_episode(np.ones((51, 7)), success="True")
    r = api.post(
        "/episodes", content=other, headers=OCTET, params={"dataset": "teleop", "success": "false"}
    )
    assert r.json()["success"] is False
    assert r.json()["extra"]["label_sources"]["success"] == "query"
    odd = realistic.teleop_episode(np.ones((52, 7)), success="maybe")
    r = api.post("/episodes", content=odd, headers=OCTET, params={"dataset": "teleop"})
    assert r.json()["success"] is None and "maybe" in r.json()["extra"]["label_notes"][0]


def test_a_trainer_reads_the_mapped_vectors_with_their_names(live: Live, tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    truth: dict[str, np.ndarray] = {}
    with WinnowClient(live.url, ADMIN_KEY) as c:
        c.http.put(
            "/datasets/arm7/config",
            json={"action_topic": "/joint_states", "observation_topic": "/cmd"},
        ).raise_for_status()
        for i in range(4):
            rows = rng.normal(size=(80 + i, 7))
            cmd = rng.normal(size=(80 + i, 7))
            data = realistic.ros2_episode(
                [
                    ("/joint_states", "sensor_msgs/msg/JointState", rows),
                    ("/cmd", "std_msgs/msg/Float64MultiArray", cmd),
                ],
                metadata={"dataset": "arm7", "task": "stack the blocks"},
            )
            truth[c.upload(data)["id"]] = rows
        live.drain()
        ep = c.http.get(f"/episodes/{next(iter(truth))}").json()
        assert [d["name"] for d in ep["actions"]] == realistic.JOINTS
        norm = c.http.get("/datasets/arm7/normalization").json()
        assert [d["name"] for d in norm["per_dim"]] == realistic.JOINTS
        report = c.http.get("/datasets/arm7/report").json()
        assert [d["name"] for d in report["actions"]["per_dim"]] == realistic.JOINTS
        manifest = c.mix(datasets=["arm7"], n=8, seed=1)
        mapping = manifest["mappings"]["arm7"]
        assert mapping["action"]["topic"] == "/joint_states"
        assert mapping["action"]["names"] == realistic.JOINTS
        assert mapping["observation"]["names"] == [f"data[{i}]" for i in range(7)]
        normed = ManifestDataset(manifest, c, cache_dir=tmp_path / "cache", normalize=True)
        raw = ManifestDataset(manifest, c, cache_dir=tmp_path / "cache")
        for norm_ep, raw_ep in zip(normed, raw, strict=True):
            assert norm_ep.actions.shape[1] == 7 and raw_ep.observations is not None
            np.testing.assert_array_equal(raw_ep.actions, truth[raw_ep.episode_id])
            assert raw_ep.observations.shape[1] == 7


def test_an_arm_and_a_gripper_on_one_joint_states_topic_are_scored_and_read_alike(
    live: Live, tmp_path: Path
) -> None:
    """Two drivers publish on one `/joint_states` (the arm at 50 Hz, the gripper at 10 Hz):
    the episode is scored, not failed as a file of ragged vectors; its dimensions are the
    seven joints; the trainer reads the array the server scored; the detail says how."""
    rng = np.random.default_rng(9)
    with WinnowClient(live.url, ADMIN_KEY) as c:
        c.http.put(
            "/datasets/cell/config", json={"action_topic": "/joint_states"}
        ).raise_for_status()
        arms = {}
        for _ in range(3):
            arm = np.cumsum(rng.normal(scale=0.01, size=(150, 6)), axis=0)
            data = realistic.shared_joint_states(
                arm,
                np.linspace(0, 0.08, 30),
                reorder_every=11,
                metadata={"dataset": "cell", "task": "pick", "success": "true"},
            )
            arms[c.upload(data)["id"]] = arm
        live.drain()
        names = [*realistic.JOINTS[:6], "finger_joint"]
        for episode_id in arms:
            ep = c.http.get(f"/episodes/{episode_id}").json()
            assert ep["status"] == "scored", ep["error"]
            assert [d["name"] for d in ep["actions"]] == names
            assert ep["metrics"]["length"]["value"] == 150
            (note,) = ep["decoding"]["action"]["notes"]
            assert "2 different joint sets" in note and "different orders" in note
        manifest = c.mix(datasets=["cell"], n=3, seed=1)
        assert manifest["mappings"]["cell"]["action"]["names"] == names
        for got in ManifestDataset(manifest, c, cache_dir=tmp_path / "cache"):
            assert got.actions.shape == (150, 7)
            np.testing.assert_array_equal(got.actions[:, :6], arms[got.episode_id])
            gripper = got.actions[:, 6]
            assert gripper[0] == 0 and gripper[-1] == 0.08 and np.all(np.diff(gripper) >= 0)


def test_a_grippers_switches_are_not_jerk(live: Live, api: httpx.Client) -> None:
    """Bridge-style actions (six end-effector deltas and a binary gripper): an episode that
    regrasps ten times is not a jerk outlier (each switch is a spike of the third difference,
    not a shaky motion), and a genuinely shaky one still is."""

    def episode(seed: int, toggles: int, shake: float = 0.0) -> np.ndarray:
        arm = smooth(200, 6, seed=seed) + np.random.default_rng(seed).normal(0, shake, (200, 6))
        gripper = np.zeros(200)
        edges = np.linspace(20, 180, toggles + 1).astype(int)
        for k in range(0, toggles, 2):
            gripper[edges[k] : edges[k + 1]] = 1.0
        return np.column_stack([arm, gripper])

    for s in range(20):
        upload(api, episode(s, 2), dataset="bridge")
    regrasp = upload(api, episode(99, 10), dataset="bridge")
    shaky = upload(api, episode(98, 2, shake=0.05), dataset="bridge")
    live.drain()
    assert "jerk_outlier" not in reasons(api, regrasp)
    assert "jerk_outlier" in reasons(api, shaky)
    ep = api.get(f"/episodes/{regrasp}").json()
    assert ep["metrics"]["discrete_dims"]["value"] == 1
    # The plot's jerk hot spots are the arm's alone: no switch is marked as a jerk.
    series = api.get(f"/episodes/{regrasp}/series", params={"points": 1000}).json()
    t = np.asarray(series["streams"]["action"]["t"]) * 1e9
    arm_only = hotspots(episode(99, 10)[:, :6], t.astype(np.int64))
    assert series["streams"]["action"]["hotspots"] == arm_only


# Decoding and scoring, whatever stores the rows: the embedded default only (they took 12-17 s
# each under coverage on a loaded day, twice over).
@pytest.mark.parametrize("settings", ["sqlite"], indirect=True)
def test_a_quaternions_sign_flip_is_not_jerk(live: Live, tmp_path: Path) -> None:
    """End-effector pose actions (geometry_msgs/PoseStamped, as ros2 bag writes them): one
    teleop recorder keeps w ≥ 0, so its quaternion flips sign as the wrist turns past 180°.
    That motion is as smooth as its twins recorded without the flip: no jerk outlier, the jerk
    and range of the continuous rotation, the same trajectory, and a trainer reads the
    continuous rotation that was scored."""
    from scipy.spatial.transform import Rotation

    from service.scoring import metrics

    def poses(seed: int, canonical: bool = False) -> np.ndarray:
        rng = np.random.default_rng(seed)
        n = 250
        turn = np.linspace(0, rng.uniform(1.3, 1.6) * np.pi, n)
        tilt = 0.2 * np.sin(np.linspace(0, 3, n) + rng.uniform(0, 1))
        q = Rotation.from_euler("xyz", np.column_stack([tilt, np.zeros(n), turn]))
        position = smooth(n, 3, seed=seed) * 0.1
        return np.column_stack([position, q.as_quat(canonical=canonical)])

    def episode(rows: np.ndarray) -> bytes:
        return realistic.ros2_episode(
            [("/action", "geometry_msgs/msg/PoseStamped", rows)],
            metadata={"dataset": "ee", "task": "turn the valve", "success": "true"},
        )

    with WinnowClient(live.url, ADMIN_KEY) as c:
        twins = [c.upload(episode(poses(s)))["id"] for s in range(12)]
        recorded = poses(30, canonical=True)
        assert np.abs(np.diff(recorded[:, 3:], axis=0)).max() > 1.5  # the flip, as recorded
        flipped = c.upload(episode(recorded))["id"]
        # Twin 3's motion, recorded by the w ≥ 0 recorder: the same trajectory.
        again = c.upload(episode(poses(3, canonical=True)))["id"]
        live.drain()
        ep = c.http.get(f"/episodes/{flipped}").json()
        assert ep["status"] == "scored", ep["error"]
        assert "jerk_outlier" not in reasons(c.http, flipped)
        turning = poses(30)
        assert ep["metrics"]["jerk"]["value"] == pytest.approx(metrics.jerk_per_step(turning))
        assert ep["metrics"]["range_utilisation"]["value"] == pytest.approx(
            float(metrics.utilisation_course(turning.min(0), turning.max(0)).mean())
        )
        (note,) = ep["decoding"]["action"]["notes"]
        assert "orientation.x/y/z/w" in note and "one continuous rotation" in note
        twin = c.http.get(f"/episodes/{twins[0]}").json()
        assert twin["decoding"]["action"]["notes"] == []
        assert f"twin {twins[3]}" in str(reasons(c.http, again)["near_duplicate"]["detail"])
        manifest = c.mix(datasets=["ee"], n=200, seed=1)  # holds every eligible episode
        read = {
            got.episode_id: got.actions
            for got in ManifestDataset(manifest, c, cache_dir=tmp_path / "cache")
        }
        np.testing.assert_allclose(read[flipped], turning)
        series = c.http.get(f"/episodes/{flipped}/series", params={"points": 1000}).json()
        t = (np.asarray(series["streams"]["action"]["t"]) * 1e9).astype(np.int64)
        assert series["streams"]["action"]["hotspots"] == hotspots(turning, t)


# Decoding and scoring, whatever stores the rows: the embedded default only (they took 12-17 s
# each under coverage on a loaded day, twice over).
@pytest.mark.parametrize("settings", ["sqlite"], indirect=True)
def test_a_continuous_joint_reported_within_one_turn_is_not_jerk(
    live: Live, tmp_path: Path
) -> None:
    """A Kinova-style arm: its wrist is a continuous joint that the driver reports within
    −π…π (sensor_msgs/JointState, as ros2 bag writes it). An episode whose wrist turns past π
    jumps by 2π in the recording; read unwrapped, it is as smooth as the others."""

    def arm(seed: int, turn: float) -> np.ndarray:
        rows = smooth(250, 7, seed=seed) * 0.3
        rows[:, 5] = np.linspace(0, turn, 250) + 0.2 * np.sin(np.linspace(0, 3, 250))
        return rows

    def episode(rows: np.ndarray) -> bytes:
        return realistic.ros2_episode(
            [("/action", "sensor_msgs/msg/JointState", rows)],
            metadata={"dataset": "gen3", "task": "open the jar", "success": "true"},
        )

    with WinnowClient(live.url, ADMIN_KEY) as c:
        for s in range(12):
            c.upload(episode(arm(s, 2.5)))  # the wrist stays inside −π…π
        turning = arm(40, 5.0) + np.array([0, 0, 0, 0, 0, 0.5, 0])
        recorded = turning.copy()
        recorded[:, 5] = (recorded[:, 5] + np.pi) % (2 * np.pi) - np.pi  # as the driver reports
        wrapped = c.upload(episode(recorded))["id"]
        live.drain()
        ep = c.http.get(f"/episodes/{wrapped}").json()
        assert ep["status"] == "scored", ep["error"]
        assert "jerk_outlier" not in reasons(c.http, wrapped)
        (note,) = ep["decoding"]["action"]["notes"]
        assert note.startswith(f"{realistic.JOINTS[5]}: an angle that wraps around 1 time")
        manifest = c.mix(datasets=["gen3"], n=200, seed=1)  # holds every eligible episode
        read = {
            got.episode_id: got.actions
            for got in ManifestDataset(manifest, c, cache_dir=tmp_path / "cache")
        }
        np.testing.assert_allclose(read[wrapped], turning, atol=1e-9)


def test_a_datasets_tasks_are_each_judged_among_their_own(live: Live, api: httpx.Client) -> None:
    """A dataset of two tasks: 30 quick picks (~100 steps) and 7 slow stackings (~400). Judged
    as one population every stacking was a length outlier (and left out of mixes); judged per
    task none is, while a pick that ran three times too long still is, in the words of its
    task. (With the MAD rule, which flagged all seven; the σ rule flags a task under ~10 %.)"""
    api.put("/datasets/two/policy", json={"outlier_rule": "mad"}).raise_for_status()
    rng = np.random.default_rng(12)
    picks = [
        upload(api, smooth(int(rng.integers(95, 106)), seed=i), dataset="two", task="pick")
        for i in range(30)
    ]
    stacks = [
        upload(api, smooth(int(rng.integers(380, 420)), seed=50 + i), dataset="two", task="stack")
        for i in range(7)
    ]
    slow_pick = upload(api, smooth(300, seed=99), dataset="two", task="pick")
    live.drain()
    assert all("length_outlier" not in reasons(api, e) for e in stacks + picks)
    flag = reasons(api, slow_pick)["length_outlier"]
    assert "(median/MAD) of the 31 baseline episodes of its task" in str(flag["detail"])
    mix = api.get("/mix", params={"datasets": "two", "n": 100}).json()
    assert mix["datasets"]["two"]["excluded"]["length_outlier"] == 1  # the index agrees
    page = api.get("/episodes", params={"dataset": "two", "reason": "length_outlier"}).json()
    assert [e["id"] for e in page["items"]] == [slow_pick]
    # A new task of three demonstrations, five times a pick's length: too few to judge by,
    # and the picks are not its peers, so none is an outlier (judged with the picks, all
    # three were); the report counts them.
    pours = [upload(api, smooth(500, seed=70 + i), dataset="two", task="pour") for i in range(3)]
    live.drain()
    assert all("length_outlier" not in reasons(api, e) for e in pours)
    report = api.get("/datasets/two/report").json()
    assert report["relative"]["small_task_episodes"] == 3
    mix = api.get("/mix", params={"datasets": "two", "n": 100}).json()
    assert mix["datasets"]["two"]["excluded"]["length_outlier"] == 1
