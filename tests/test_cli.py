"""The `winnow` command as a user runs it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from service.config import Settings, settings_table
from service.db import migrate
from tests.conftest import Live

ROOT = Path(__file__).resolve().parents[1]


def winnow(*args: str, data_dir: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "WINNOW_DATA_DIR": str(data_dir)}
    return subprocess.run(
        [sys.executable, "-m", "service", *args],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_migrate_keys_and_worker(tmp_path: Path) -> None:
    data = tmp_path / "data"
    out = winnow("migrate", data_dir=data)
    head = migrate.head()
    assert out.returncode == 0 and f"at revision {head} (head {head})" in out.stdout
    created = winnow("keys", "create", "--role", "robot", "--name", "arm-3", data_dir=data)
    assert created.returncode == 0, created.stderr
    token = created.stdout.strip()
    assert token.startswith("wn_") and "shown only once" in created.stderr
    listed = winnow("keys", "list", data_dir=data).stdout
    # The secret is urlsafe base64 and may itself hold "_": split only on the first two.
    _, key_id, secret = token.split("_", 2)
    assert "robot" in listed and "arm-3" in listed and secret not in listed
    assert winnow("keys", "revoke", key_id, data_dir=data).stdout.strip() == f"revoked {key_id}"
    assert "revoked" in winnow("keys", "list", data_dir=data).stdout
    assert winnow("keys", "revoke", "nope", data_dir=data).returncode == 1
    bad = winnow("keys", "create", "--role", "root", data_dir=data)
    assert bad.returncode == 2 and "invalid choice" in bad.stderr
    assert "queue empty" in winnow("worker", "--until-empty", data_dir=data).stdout


def test_bad_configuration_is_one_clear_line(tmp_path: Path) -> None:
    env = {**os.environ, "WINNOW_PORT": "http", "WINNOW_DATA_DIR": str(tmp_path)}
    out = subprocess.run(
        [sys.executable, "-m", "service", "migrate"],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 1 and "invalid configuration: WINNOW_PORT" in out.stderr


def test_demo_uploads_good_and_bad_episodes(live: Live, capsys: pytest.CaptureFixture[str]) -> None:
    from service.demo import run_demo, scene_files

    key = live.key("admin")
    assert run_demo(live.url, key, wait_s=0) == 0
    with live.client() as c:
        items = c.get("/episodes", params={"dataset": "demo_pick"}).json()["items"]
        scene = c.get("/episodes", params={"dataset": "pick_place,wipe_table"}).json()["items"]
    assert len(items) == 5  # 4 encodings + the short one; bad files were refused
    assert len(scene) == len(scene_files())  # the curation scene, every file distinct
    live.drain()
    with live.client() as c:
        episodes = c.get("/episodes", params={"dataset": "demo_pick"}).json()["items"]
        flagged = c.get("/flags/summary").json()
    assert {e["status"] for e in episodes} == {"scored"}
    assert {"nan_or_inf", "jerk_outlier", "length_outlier"} <= set(flagged["pick_place"])
    # Its smooth episodes are each their own demonstration: one twin, by design, not all.
    assert flagged["pick_place"]["near_duplicate"] == 1
    short = [e for e in episodes if e["metrics"]["length"]["value"] == 3]
    assert [f["reason"] for f in short[0]["flags"]] == ["too_short"]
    assert run_demo(live.url, key, wait_s=0) == 0  # again: duplicates, now with metrics shown
    out = capsys.readouterr().out
    assert "duplicate of" in out and "flags: too_short" in out and "quality=" in out


def test_readme_lists_every_setting() -> None:
    readme = (ROOT / "README.md").read_text()
    assert settings_table() in readme, "README settings table is stale: paste settings_table()"
    for name in Settings.model_fields:
        assert f"WINNOW_{name.upper()}" in readme


def test_settings_from_env() -> None:
    s = Settings.from_env({"WINNOW_WORKERS": "3", "WINNOW_MAX_UPLOAD_BYTES": "1000"})
    assert (s.workers, s.max_upload_bytes) == (3, 1000)
    assert s.resolved_database_url.startswith("sqlite:///") and s.resolved_blob_url.startswith(
        "file://"
    )


def test_commands_on_the_servers_data_say_where_they_looked(tmp_path: Path) -> None:
    elsewhere = tmp_path / "not-the-data-dir"
    out = winnow("keys", "create", "--role", "admin", data_dir=elsewhere)
    where = (elsewhere / "winnow.db").resolve()
    assert out.returncode == 2 and f"no Winnow database at {where}" in out.stderr
    assert "--data-dir" in out.stderr and out.stdout == ""  # no key printed
    assert not where.exists()  # and no second, empty database made
    assert winnow("rescore", data_dir=elsewhere).returncode == 2
    assert winnow("keys", "list", data_dir=elsewhere).returncode == 2
    assert winnow("worker", "--until-empty", data_dir=elsewhere).returncode == 2


def test_demo_targets_the_port_the_server_was_given(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    import service.demo
    from service.cli import main

    seen: list[str] = []

    def run_demo(url: str, key: str, wait_s: float) -> int:
        seen.append(url)
        return 0

    monkeypatch.setattr(service.demo, "run_demo", run_demo)
    monkeypatch.setenv("WINNOW_DATA_DIR", str(tmp_path))
    monkeypatch.setenv("WINNOW_PORT", "8123")
    assert main(["demo", "--key", "k"]) == 0
    monkeypatch.setenv("WINNOW_HOST", "0.0.0.0")  # listening everywhere: talk to loopback
    assert main(["demo", "--key", "k", "--wait", "1"]) == 0
    assert main(["demo", "--key", "k", "--url", "http://10.0.0.5:9000"]) == 0
    assert seen == ["http://127.0.0.1:8123", "http://127.0.0.1:8123", "http://10.0.0.5:9000"]


@pytest.mark.parametrize("settings", ["sqlite"], indirect=True)
def test_the_readme_upload_example_works_as_written(live: Live, tmp_path: Path) -> None:
    """The "Using it" block, run by bash as a newcomer would: it makes its own episode.mcap."""
    import json
    import re

    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Using it", 1)[1]
    block = re.search(r"```sh\n(.*?)```", section, re.S)
    assert block is not None
    script = block.group(1).replace(".venv/bin/", f"{Path(sys.executable).parent}/")
    script = script.replace("http://127.0.0.1:8000", live.url)
    env = {**os.environ, "WINNOW_DATA_DIR": str(live.settings.data_dir)}
    out = subprocess.run(
        ["bash", "-euo", "pipefail", "-c", script],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    episode = json.loads(out.stdout.splitlines()[-1])
    assert episode["dataset"] == "pick" and episode["duplicate"] is False
    assert (tmp_path / "episode.mcap").stat().st_size == episode["size_bytes"]
