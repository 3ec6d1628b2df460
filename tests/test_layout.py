"""A dataset's dimension order: episodes whose publisher lists the joints in another order (a
driver update) are read in the dataset's order by name, and episodes naming other dimensions
(another robot) are flagged, kept out of the statistics and refused by a trainer's reader."""

from __future__ import annotations

import io
import json
from pathlib import Path

import httpx
import numpy as np
import pytest
from mcap.writer import Writer
from winnow_client import WinnowClient
from winnow_client.dataset import ManifestDataset
from winnow_client.dataset import decode as client_decode
from winnow_client.layout import arranged, fit

from service.datasets.repository import get_config, pin_names
from service.db.engine import transaction
from service.mcapio.decode import TopicMapping, decode_episode
from service.mcapio.reader import Limits
from tests import realistic
from tests.conftest import ADMIN_KEY, Live
from tests.factory import reasons

JOINTS = realistic.JOINTS
# The same arm after a driver update: ros2_control's joint_state_broadcaster lists the joints
# in the order of the hardware interfaces, not of the URDF.
UPDATED = ["elbow", "gripper", "shoulder_lift", "shoulder_pan", "wrist_1", "wrist_2", "wrist_3"]
LIMITS = Limits(64 << 20, 64 << 20)


def joint_states(rows: np.ndarray, joints: list[str], **meta: str) -> bytes:
    """A ROS 2 `/joint_states` episode whose messages list `joints` in this order; `rows`
    holds the values in that order."""
    return realistic.ros2_episode(
        [("/joint_states", "sensor_msgs/msg/JointState", rows)],
        metadata=meta or None,
        joints=joints,
    )


def in_order(truth: np.ndarray, joints: list[str], order: list[str]) -> np.ndarray:
    """`truth` (columns named `order`) as a publisher listing `joints` would send it."""
    return truth[:, [order.index(j) for j in joints]]


def test_fit_reorders_the_same_names_and_explains_other_ones() -> None:
    assert fit(["a", "b"], ["a", "b"]).order is None
    assert fit(["b", "c", "a"], ["a", "b", "c"]).order == [2, 0, 1]
    why = fit(["a", "b", "x"], ["a", "b", "c", "d"]).mismatch
    assert why is not None
    assert (
        "3 dimensions" in why and "missing c, d" in why and "not in the dataset's order: x" in why
    )
    assert "repeat" in str(fit(["a", "a", "b"], ["a", "b", "a"]).mismatch)
    many = fit([f"j{i}" for i in range(100)], ["k"]).mismatch
    assert many is not None and "(100 in all)" in many and len(many) < 400
    values = np.arange(6.0).reshape(2, 3)
    out, names, f = arranged(values, ["b", "c", "a"], ["a", "b", "c"])
    assert names == ["a", "b", "c"] and f.reordered
    np.testing.assert_array_equal(out, values[:, [2, 0, 1]])
    same, _, f = arranged(values, ["b", "c", "a"], None)
    assert same is values and not f.reordered and f.mismatch is None


def test_an_episode_is_read_in_the_dataset_order_on_the_server_and_in_the_client(
    tmp_path: Path,
) -> None:
    truth = np.cumsum(np.random.default_rng(1).normal(0, 0.01, (120, 7)), axis=0)
    path = tmp_path / "updated.mcap"
    path.write_bytes(joint_states(in_order(truth, UPDATED, JOINTS), UPDATED))
    plain = decode_episode(path, {"action": TopicMapping("/joint_states")}, LIMITS)
    assert list(plain.streams["action"].names) == UPDATED  # as the file lists them
    pinned = TopicMapping("/joint_states", None, tuple(JOINTS))
    ep = decode_episode(path, {"action": pinned}, LIMITS)
    assert ep.decoders["action"] == "fast" and not ep.mismatched
    np.testing.assert_array_equal(ep.streams["action"].values, truth)
    assert ep.decoding["action"]["names"] == JOINTS
    assert any("another order than the dataset's" in n for n in ep.decoding["action"]["notes"])
    _, actions, _, _ = client_decode(path, "/joint_states", action_names=JOINTS)
    np.testing.assert_array_equal(actions, truth)
    # Another robot's six joints do not fit: recorded on the server, refused by the client.
    six = tmp_path / "six.mcap"
    six.write_bytes(joint_states(truth[:, :6], JOINTS[:6]))
    other = decode_episode(six, {"action": pinned}, LIMITS)
    assert "missing gripper" in other.mismatched["action"]
    assert other.streams["action"].values.shape == (120, 6)  # scored as it is, and flagged
    with pytest.raises(ValueError, match="missing gripper"):
        client_decode(six, "/joint_states", action_names=JOINTS)


def _json_episode(keys: list[str], rows: np.ndarray) -> bytes:
    """A JSON recorder whose objects' keys come out in `keys` order (a dict built from a set,
    a different writer version): named fields, not an array."""
    buf = io.BytesIO()
    w = Writer(buf)
    w.start(profile="", library="json-recorder")
    sid = w.register_schema("ArmCommand", "jsonschema", b'{"type": "object"}')
    cid = w.register_channel("/cmd", "json", sid)
    for i, row in enumerate(rows):
        t = realistic.T0 + i * realistic.DT
        body = {k: float(v) for k, v in zip(keys, row, strict=True)}
        w.add_message(cid, t, json.dumps(body).encode(), t, sequence=i)
    w.finish()
    return buf.getvalue()


def test_json_fields_written_in_another_key_order_are_read_by_name(tmp_path: Path) -> None:
    truth = np.random.default_rng(2).normal(size=(40, 3))
    path = tmp_path / "cmd.mcap"
    path.write_bytes(_json_episode(["z", "x", "y"], truth[:, [2, 0, 1]]))
    ep = decode_episode(path, {"action": TopicMapping("/cmd", None, ("x", "y", "z"))}, LIMITS)
    np.testing.assert_array_equal(ep.streams["action"].values, truth)
    _, actions, _, _ = client_decode(path, "/cmd", action_names=["x", "y", "z"])
    np.testing.assert_array_equal(actions, truth)


def test_the_first_pin_wins_and_a_changed_mapping_pins_nothing(live: Live) -> None:
    m = TopicMapping("/action")  # the convention's default: the dataset has no config row
    with transaction(live.runtime.factory) as s:
        assert pin_names(s, "fresh", "action", m, JOINTS) == tuple(JOINTS)
    with transaction(live.runtime.factory) as s:  # a second worker, a moment later
        assert pin_names(s, "fresh", "action", m, UPDATED) == tuple(JOINTS)
        assert pin_names(s, "fresh", "action", TopicMapping("/other"), UPDATED) is None
        assert get_config(s, "fresh").action_names == JOINTS


def test_a_driver_update_and_another_robot_in_one_dataset(live: Live, tmp_path: Path) -> None:
    """The first episode pins the order; later ones listing the joints in another order are
    read in it (statistics, manifests and the trainer's arrays line up by joint); a six-joint
    arm's episode is flagged and left out; a curator can set the order, and a typo is a 422."""
    rng = np.random.default_rng(3)
    truth: dict[str, np.ndarray] = {}
    meta = {"dataset": "arm", "task": "stack the blocks", "success": "true"}
    with WinnowClient(live.url, ADMIN_KEY) as c:
        put = c.http.put("/datasets/arm/config", json={"action_topic": "/joint_states"})
        put.raise_for_status()
        # Each joint its own scale, so columns mixed up show in the statistics.
        scale = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 0.01])
        for i, joints in enumerate([JOINTS, JOINTS, UPDATED, UPDATED]):
            rows = scale * (1 + np.cumsum(rng.normal(0, 0.01, (100 + i, 7)), axis=0))
            eid = c.upload(joint_states(in_order(rows, joints, JOINTS), joints, **meta))["id"]
            truth[eid] = rows
            if i == 0:
                live.drain()  # the first scored episode pins the order
        arm6 = scale[:6] * (1 + np.cumsum(rng.normal(0, 0.01, (100, 6)), axis=0))
        six = c.upload(joint_states(arm6, JOINTS[:6], **meta))["id"]
        live.drain()

        cfg = c.http.get("/datasets/arm/config").json()
        assert cfg["action_names"] == JOINTS and cfg["observation_names"] is None
        for eid in truth:
            ep = c.http.get(f"/episodes/{eid}").json()
            assert ep["status"] == "scored" and "dimension_mismatch" not in reasons(c.http, eid)
            assert [d["name"] for d in ep["actions"]] == JOINTS
        flag = reasons(c.http, six)["dimension_mismatch"]
        assert "actions: its 6 dimensions" in str(flag["detail"]) and "missing gripper" in str(
            flag["detail"]
        )
        everything = np.concatenate(list(truth.values()))
        norm = c.http.get("/datasets/arm/normalization").json()
        assert [d["name"] for d in norm["per_dim"]] == JOINTS
        np.testing.assert_allclose([d["mean"] for d in norm["per_dim"]], everything.mean(axis=0))
        report = c.http.get("/datasets/arm/report").json()
        np.testing.assert_allclose(
            [d["mean"] for d in report["actions"]["per_dim"]], everything.mean(axis=0)
        )

        manifest = c.mix(datasets=["arm"], n=8, seed=1, stats=True)
        assert manifest["datasets"]["arm"]["excluded"] == {"dimension_mismatch": 1}
        assert manifest["mappings"]["arm"]["action"]["names"] == JOINTS
        stats = manifest["normalization"]["arm"]
        assert stats["dims"] == 7  # the six-joint episode does not take them from the rest
        for got in ManifestDataset(manifest, c, cache_dir=tmp_path / "cache"):
            np.testing.assert_array_equal(got.actions, truth[got.episode_id])
        tolerant = c.mix(datasets=["arm"], n=20, seed=1, tolerate="dimension_mismatch")
        entry = next(e for e in tolerant["entries"] if e["episode_id"] == six)
        with pytest.raises(ValueError, match="does not fit the dataset's dimension order"):
            ManifestDataset(tolerant, c, cache_dir=tmp_path / "cache").load(entry)

        # A curator's order: checked first, applied by a rescore.
        typo = [*JOINTS[:6], "griper"]
        r = c.http.put(
            "/datasets/arm/config", json={"action_topic": "/joint_states", "action_names": typo}
        )
        assert r.status_code == 422 and "fits these action_names" in r.text
        twice = c.http.put(
            "/datasets/arm/config",
            json={"action_topic": "/joint_states", "action_names": ["elbow", "elbow"]},
        )
        assert twice.status_code == 422 and "distinct" in twice.text
        body = {"action_topic": "/joint_states", "action_names": UPDATED}
        r = c.http.put("/datasets/arm/config", json=body)
        assert r.status_code == 200, r.text
        check = r.json()["check"]
        assert {e["episode_id"] for e in check["episodes"] if e["mismatched"]} == {six}
        live.drain()
        for eid in truth:
            ep = c.http.get(f"/episodes/{eid}").json()
            assert [d["name"] for d in ep["actions"]] == UPDATED
        manifest = c.mix(datasets=["arm"], n=8, seed=1)
        for got in ManifestDataset(manifest, c, cache_dir=tmp_path / "cache"):
            np.testing.assert_array_equal(
                got.actions, in_order(truth[got.episode_id], UPDATED, JOINTS)
            )
        # A PUT that leaves the names out keeps them while the topic stays; a new topic
        # pins again from its first episode scored.
        dry = c.http.put(
            "/datasets/arm/config", json={"action_topic": "/joint_states"}, params={"dry_run": 1}
        ).json()
        assert dry["check"]["applied"] is False and dry["action_names"] == UPDATED  # as kept
        elsewhere = {"action_topic": "/arm/joint_states"}
        dry = c.http.put("/datasets/arm/config", json=elsewhere, params={"dry_run": 1}).json()
        assert dry["action_names"] is None  # another topic: pinned again when scored
        keep = c.http.put("/datasets/arm/config", json={"action_topic": "/joint_states"})
        assert keep.json()["action_names"] == UPDATED


def test_dimension_names_are_validated(api: httpx.Client) -> None:
    hostile: tuple[object, ...] = (
        [],
        [""],
        ["a"] * 2,
        ["x" * 201],
        ["a\x00b"],
        [1, 2],
        "abc",
        [None],
    )
    for names, status in ((h, 422) for h in hostile):
        body = {"action_names": names}
        r = api.put("/datasets/nothing/config", json=body)
        assert r.status_code == status, (names, r.status_code, r.text[:200])
    r = api.put("/datasets/nothing/config", json={"action_names": [f"j{i}" for i in range(4097)]})
    assert r.status_code == 422
    for drop in ([""], ["a", "a"], ["a\x00"], [f"j{i}" for i in range(4097)], "a", [3]):
        r = api.put("/datasets/nothing/config", json={"action_drop": drop})
        assert r.status_code == 422, (drop, r.status_code)
    assert api.put("/datasets/nothing/config", json={"action_drop": []}).status_code == 200


def test_a_local_conversion_reads_every_file_in_the_first_ones_order(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`winnow-client convert` (no server): the first file read pins the order, a file
    listing the joints in another order is read in it, another robot's file is skipped and
    said so; the dataset's features carry the joint names."""
    pq = pytest.importorskip("pyarrow.parquet")
    from winnow_client.cli import main

    rng = np.random.default_rng(4)
    src = tmp_path / "bags"
    src.mkdir()
    truth = [np.cumsum(rng.normal(0, 0.01, (60, 7)), axis=0) + k for k in range(2)]
    (src / "a.mcap").write_bytes(joint_states(truth[0], JOINTS, task="wipe"))
    (src / "b.mcap").write_bytes(
        joint_states(in_order(truth[1], UPDATED, JOINTS), UPDATED, task="wipe")
    )
    (src / "c.mcap").write_bytes(joint_states(truth[1][:, :6], JOINTS[:6], task="wipe"))
    out = tmp_path / "lerobot"
    args = [
        "convert",
        "mcap-to-lerobot",
        str(src),
        "--out",
        str(out),
        "--action-topic",
        "/joint_states",
    ]
    assert main(args) == 0
    said = capsys.readouterr().err
    assert "skipped c: its action does not fit" in said and "missing gripper" in said
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["features"]["action"]["names"] == JOINTS
    table = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet").to_pydict()
    actions = np.array(table["action"])
    episodes = np.array(table["episode_index"])
    assert sorted(set(episodes.tolist())) == [0, 1]
    for k in (0, 1):
        rows = actions[episodes == k]
        match = [t for t in truth if np.allclose(rows[0], t[0], atol=1e-5)]
        assert len(match) == 1
        np.testing.assert_allclose(rows, match[0][: len(rows)], atol=1e-5)  # float32


def test_a_local_conversion_reads_the_field_and_leaves_out_what_a_dataset_would(
    tmp_path: Path,
) -> None:
    """`convert --action-field velocity --action-drop gripper`: what a dataset's
    action_field and action_drop make of the same files on the server."""
    pq = pytest.importorskip("pyarrow.parquet")
    from winnow_client.cli import main

    rows = np.cumsum(np.random.default_rng(8).normal(0, 0.01, (50, 7)), axis=0)
    src = tmp_path / "bags"
    src.mkdir()
    (src / "a.mcap").write_bytes(joint_states(rows, JOINTS, task="wipe"))
    out = tmp_path / "lerobot"
    base = ["convert", "mcap-to-lerobot", str(src), "--out", str(out)]
    args = [*base, "--action-topic", "/joint_states", "--action-field", "velocity"]
    assert main([*args, "--action-drop", "gripper"]) == 0
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["features"]["action"]["names"] == JOINTS[:6]
    table = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet").to_pydict()
    np.testing.assert_allclose(np.array(table["action"]), rows[:, :6] * 0.5, atol=1e-6)
    with pytest.raises(SystemExit, match="field 'speed'"):
        main(
            [
                *base[:4],
                str(tmp_path / "other"),
                "--action-topic",
                "/joint_states",
                "--action-field",
                "speed",
            ]
        )
    with pytest.raises(SystemExit, match="one topic"):
        main([*args, "--observation-topic", "/joint_states", "--observation-field", "position"])


def test_a_joint_that_never_has_a_reading_is_named_and_can_be_left_out(
    live: Live, tmp_path: Path
) -> None:
    """A driver that publishes a passive joint as NaN in every message: every episode is
    flagged nan_or_inf, the detail names the joint and the setting, and `action_drop` leaves
    it out (a rescore, no re-upload); the trainer reads the same seven columns."""
    rng = np.random.default_rng(6)
    names = [*JOINTS, "finger_mimic"]
    meta = {"dataset": "mimic", "task": "grasp", "success": "true"}
    truth: dict[str, np.ndarray] = {}
    with WinnowClient(live.url, ADMIN_KEY) as c:
        c.http.put(
            "/datasets/mimic/config", json={"action_topic": "/joint_states"}
        ).raise_for_status()
        for _ in range(3):
            rows = np.cumsum(rng.normal(0, 0.01, (80, 7)), axis=0)
            sent = np.column_stack([rows, np.full(80, np.nan)])
            truth[c.upload(joint_states(sent, names, **meta))["id"]] = rows
        live.drain()
        for eid in truth:
            detail = str(reasons(c.http, eid)["nan_or_inf"]["detail"])
            assert "action dimension finger_mimic never hold a finite value" in detail
            assert "action_drop" in detail
        body = {"action_topic": "/joint_states", "action_drop": ["finger_mimic"]}
        r = c.http.put("/datasets/mimic/config", json=body)
        assert r.status_code == 200, r.text
        assert r.json()["action_names"] is None  # other dimensions: pinned afresh
        live.drain()
        for eid in truth:
            assert reasons(c.http, eid) == {}
            ep = c.http.get(f"/episodes/{eid}").json()
            assert [d["name"] for d in ep["actions"]] == JOINTS
            assert any("action_drop: finger_mimic" in n for n in ep["decoding"]["action"]["notes"])
        manifest = c.mix(datasets=["mimic"], n=3, seed=2)
        assert manifest["mappings"]["mimic"]["action"]["drop"] == ["finger_mimic"]
        for got in ManifestDataset(manifest, c, cache_dir=tmp_path / "cache"):
            np.testing.assert_array_equal(got.actions, truth[got.episode_id])
