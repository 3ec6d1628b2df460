"""The curator UI's editing views in Chromium: the failed list, the mapping editor with its dry
run, named dimensions, bulk verdicts by selection and by filter, and label edits with their
history. Screenshots go to test-artifacts/ui/ like the other UI tests'."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from tests.browser import UI
from tests.conftest import ADMIN_KEY, Live
from tests.factory import OCTET
from tests.realistic import JOINTS, ros2_episode

pytestmark = pytest.mark.parametrize("settings", ["sqlite"], indirect=True)


def _arm_and_broken(live: Live) -> dict[str, list[str]]:
    """JointState episodes in `arm` (mapped to /joint_states, so dimensions carry joint names),
    and in `broken`, whose mapping names a field the messages lack: they fail to score."""
    rng = np.random.default_rng(0)
    ids: dict[str, list[str]] = {"arm": [], "broken": []}
    with live.client() as api:
        api.put("/datasets/arm/config", json={"action_topic": "/joint_states"}).raise_for_status()
        api.put(
            "/datasets/broken/config",
            json={"action_topic": "/joint_states", "action_field": "nope"},
        ).raise_for_status()
        for name, count in (("arm", 3), ("broken", 2)):
            for _ in range(count):
                rows = np.cumsum(rng.normal(0, 0.01, (120, len(JOINTS))), axis=0)
                meta = {"dataset": name, "task": "pick the cube", "success": "true"}
                data = ros2_episode([("/joint_states", "sensor_msgs/msg/JointState", rows)], meta)
                r = api.post("/episodes", content=data, headers=OCTET)
                ids[name].append(r.json()["id"])
    live.drain()
    return ids


def test_failed_list_mapping_editor_dry_run_and_named_dimensions(ui: UI, live: Live) -> None:
    ids = _arm_and_broken(live)
    ui.sign_in(ADMIN_KEY)
    # The datasets page's failed count leads to the failed episodes, each with its error.
    ui.page.click("#datasets tr[data-dataset='broken'] a[href*='show=failed']")
    ui.page.wait_for_selector("#queue tr[data-id]")
    assert ui.page.locator("#queue tr[data-id]").count() == 2
    assert "no field 'nope'" in ui.page.locator("#queue").inner_text()
    ui.shot("failed-list")

    # The mapping editor: a dry run shows what the stored episodes would decode to.
    ui.go("#/datasets/broken", "#config-json")
    mapping = json.loads(ui.page.input_value("#config-json"))
    assert mapping["action_field"] == "nope"
    ui.page.fill("#config-json", json.dumps({**mapping, "action_field": None}, indent=2))
    ui.page.click("#config-preview")
    ui.page.wait_for_selector("#check-table")
    check = ui.page.locator("#config-check").inner_text()
    assert "2 of the 2 most recent episodes decode (nothing changed)" in check
    assert JOINTS[0] in check
    with live.client() as api:
        assert api.get("/datasets/broken/config").json()["action_field"] == "nope"
    ui.shot("mapping-dry-run")
    ui.page.click("#config-save")
    ui.page.wait_for_selector("#banner.info:not([hidden])")
    with live.client() as api:
        assert api.get("/datasets/broken/config").json()["action_field"] is None
        live.drain()
        assert {api.get(f"/episodes/{e}").json()["status"] for e in ids["broken"]} == {"scored"}

    # Dimensions carry the joint names from JointState, in the table and the plot's legend.
    ui.go(f"#/episodes/{ids['arm'][0]}", "#chart-action canvas")
    text = ui.page.locator("main").inner_text()
    for joint in JOINTS:
        assert joint in text
    ui.shot("named-dimensions")
    ui.check_clean()


def test_bulk_review_by_shift_click_and_by_filter(
    ui: UI, live: Live, scene: dict[str, Any]
) -> None:
    ui.sign_in(live.key("curator"))
    ui.go("#/flagged?reviewed=false", "#queue tr[data-id]")
    rows = ui.page.locator("#queue tr[data-id]")
    assert rows.count() >= 4
    ids = [rows.nth(i).get_attribute("data-id") for i in range(rows.count())]
    rows.nth(0).locator("input.pick").click()
    rows.nth(2).locator("input.pick").click(modifiers=["Shift"])  # takes the row between
    assert ui.page.locator("#picked").inner_text() == "3 selected"
    ui.page.fill("#bulk-note", "blurry wrist camera")
    ui.shot("bulk-selected")
    ui.page.click("#bulk-drop")
    ui.page.wait_for_selector("#banner.info:not([hidden])")
    for eid in ids[:3]:
        ui.page.wait_for_selector(f"#queue tr[data-id='{eid}'] .badge.drop")
    with live.client() as api:
        for eid in ids[:3]:
            (review,) = api.get(f"/episodes/{eid}/reviews").json()
            assert (review["verdict"], review["note"]) == ("drop", "blurry wrist camera")
        assert api.get(f"/episodes/{ids[3]}").json()["verdict"] is None
    # Every episode of the filter (flagged, not yet reviewed), after a dry-run count.
    ui.page.once("dialog", lambda d: d.accept())
    ui.page.click("#bulk-keep-all")
    ui.page.wait_for_selector(f"#queue tr[data-id='{ids[3]}'] .badge.keep")
    ui.shot("bulk-filter")
    with live.client() as api:
        left = api.get("/episodes", params={"flagged": "true", "reviewed": "false"}).json()
        assert left["items"] == []
        assert api.get(f"/episodes/{ids[0]}").json()["verdict"] == "drop"  # not re-reviewed
    ui.check_clean()


def test_episode_label_edit_history_and_reviewer_names(
    ui: UI, live: Live, scene: dict[str, Any]
) -> None:
    eid = scene["ids"][0]
    ui.sign_in(live.key("curator"))
    ui.go(f"#/episodes/{eid}", "#edit-labels")
    ui.page.fill("#edit-task", "pick the red cube")
    ui.page.select_option("#edit-success", "false")
    ui.page.fill("#edit-note", "operator's log says it slipped")
    ui.page.click("#edit-save")
    ui.page.wait_for_selector("#edit-history")
    history = ui.page.locator("#edit-history").inner_text()
    assert "pick the red cube" in history and "slipped" in history and "test curator" in history
    ui.page.click("#review-keep")
    ui.page.wait_for_selector("#review-history .badge.keep")
    assert "test curator" in ui.page.locator("#review-history").inner_text()
    # The curator cannot delete; the button is an admin's.
    assert ui.page.locator("#delete-episode").count() == 0
    ui.shot("labels-edited")
    with live.client() as api:
        episode = api.get(f"/episodes/{eid}").json()
    assert (episode["task"], episode["success"]) == ("pick the red cube", False)
    ui.check_clean()


def test_mixing_page_groups_weight_sets_and_budgets(
    ui: UI, live: Live, scene: dict[str, Any]
) -> None:
    with live.client() as api:
        api.put(
            "/weight-sets/curated",
            json={"weights": {"pick_place": 1, "wipe_table": 3}, "source": "hand-set"},
        ).raise_for_status()
        grouped = api.get(
            "/mix", params={"strategy": "uniform", "group_by": "robot_id", "n": 30, "seed": 0}
        ).json()
    ui.sign_in(live.key("trainer"))
    ui.go("#/mixing?strategy=uniform&group_by=robot_id&n=30&seed=0", "#mix-groups")
    rows = ui.page.locator("#mix-groups tbody tr").all_inner_texts()
    assert len(rows) == len(grouped["groups"])
    for g, v in grouped["groups"].items():
        assert any(r.startswith(g) and f"\t{v['count']}\t" in r for r in rows), rows
    assert "curated" in ui.page.locator("#weight-sets").inner_text()
    ui.shot("groups")
    ui.page.select_option("#mix-weight-set", "curated")
    ui.page.fill("#mix-budget", "0.5")
    ui.page.click("#mix-form button[type=submit]")
    ui.page.wait_for_selector("#mix-budget-note")
    assert "weight_set=curated" in ui.page.url and "strategy=weights" in ui.page.url
    assert "null" not in ui.page.locator("#mix-preview").inner_text()
    ui.shot("weights-budget")
    ui.check_clean()
