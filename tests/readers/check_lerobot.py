"""Winnow's LeRobot exports, loaded by LeRobot itself: v3.0 with LeRobot 0.4.4's
LeRobotDataset, v2.1 with LeRobot 0.3.3's (the last release that reads v2.1), each compared
with the source MCAP files decoded by the mcap library.

    .venv/bin/python -m tests.readers.check_lerobot [--venvs DIR]

Not part of the default test run: it installs two LeRobot releases into their own venvs
(several GB with torch; made once under --venvs, default /tmp/winnow-readers, and reused). It
runs the real path: a Winnow server in this process (SQLite + local files in a temp dir)
scores ROS 2 camera episodes, stores a trimmed manifest that repeats episodes, exports it in
both versions with a validation split, and downloads the archives.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
KEY = "reader-check-admin-key-0123456789"
READERS = {"v3.0": "0.4.4", "v2.1": "0.3.3"}


def _venv(root: Path, lerobot: str) -> Path:
    """A venv with LeRobot `lerobot` over the shared torch venv (made once, then reused)."""
    base = root / "torch"
    if not (base / "ok").exists():
        subprocess.run([sys.executable, "-m", "venv", str(base)], check=True)
        pip = [str(base / "bin" / "pip"), "install", "-q"]
        subprocess.run([*pip, "-r", str(HERE / "requirements-torch.txt")], check=True)
        (base / "ok").touch()
    env = root / f"lerobot-{lerobot}"
    if not (env / "ok").exists():
        subprocess.run([sys.executable, "-m", "venv", str(env)], check=True)
        site = next((env / "lib").glob("python3.*")) / "site-packages"
        base_site = next((base / "lib").glob("python3.*")) / "site-packages"
        (site / "zz_shared_torch.pth").write_text(f"{base_site}\n")
        pip = [str(env / "bin" / "pip"), "install", "-q"]
        # --no-deps: LeRobot pins torch releases older than this machine's; its dataset
        # loader runs on the shared one, and what the loader imports is listed by hand.
        subprocess.run([*pip, "--no-deps", f"lerobot=={lerobot}"], check=True)
        req = HERE / f"requirements-lerobot-{lerobot.rsplit('.', 1)[0]}.txt"
        subprocess.run([*pip, "-r", str(req)], check=True)
        (env / "ok").touch()
    return env / "bin" / "python"


def _episodes() -> list[tuple[bytes, dict[int, bytes]]]:
    from tests.cameras import ros2_camera_episode

    rng = np.random.default_rng(21)
    out = []
    for k in range(5):
        steps = 80 + 7 * k
        actions = np.cumsum(rng.normal(0, 0.05, (steps, 7)), axis=0)
        actions[:10] = actions[10]  # an idle head, trimmed away
        states = np.cumsum(rng.normal(0, 0.05, (steps, 7)), axis=0)
        meta = {"dataset": "cams", "task": f"task {k % 2}", "robot_id": f"robot-{k % 3}"}
        out.append(ros2_camera_episode(actions, states, metadata={**meta, "success": "true"}))
    return out


def _export(tmp: Path) -> tuple[dict[str, Path], dict[str, Any], dict[str, bytes]]:
    """Serve, upload, score, store a manifest, export it twice; (roots, manifest, files)."""
    from fastapi.testclient import TestClient

    from service.app import create_app, prepare
    from service.config import Settings
    from service.jobs.worker import Worker
    from service.runtime import Runtime
    from service.scoring.registry import load_scorers

    settings = Settings(data_dir=tmp / "data", workers=0, bootstrap_admin_key=KEY)
    rt = Runtime.open(settings)
    prepare(rt)
    files: dict[str, bytes] = {}
    roots: dict[str, Path] = {}
    try:
        with TestClient(create_app(settings, runtime=rt)) as api:
            api.headers["Authorization"] = f"Bearer {KEY}"
            for data, _ in _episodes():
                r = api.post(
                    "/episodes", content=data, headers={"Content-Type": "application/octet-stream"}
                )
                r.raise_for_status()
                files[r.json()["id"]] = data
            worker = Worker(settings, rt.factory, rt.blobs, load_scorers())
            worker.run(until_empty=True)
            mix = api.post(
                "/mixes", params={"n": 9, "seed": 2, "trim": "true", "replacement": "true"}
            )
            mix.raise_for_status()
            manifest = mix.json()
            for fmt in ("lerobot-v3", "lerobot-v2.1"):
                body = {"format": fmt, "validation": 0.3, "split_by": "robot_id"}
                e = api.post(f"/mixes/{manifest['id']}/exports", json=body)
                e.raise_for_status()
                worker.run(until_empty=True)
                done = api.get(e.json()["links"]["self"]).json()
                assert done["state"] == "done", done
                archive = api.get(done["links"]["archive"]).content
                with tarfile.open(fileobj=io.BytesIO(archive)) as t:
                    t.extractall(tmp / fmt, filter="data")
                (roots[fmt],) = list((tmp / fmt).iterdir())
    finally:
        rt.close()
    return roots, manifest, files


def _provenance(root: Path, version: str) -> list[dict[str, Any]]:
    """Each exported episode's Winnow provenance, from the layout's episodes metadata."""
    if version == "v3.0":
        import pyarrow.parquet as pq

        table = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
        keys = [k for k in table if k.startswith("winnow/")]
        return [
            {k.removeprefix("winnow/"): table[k][i] for k in keys}
            for i in range(len(table["episode_index"]))
        ]
    lines = (root / "meta/episodes.jsonl").read_text().splitlines()
    return [json.loads(x)["winnow"] for x in lines]


def _compare(
    dump: dict[str, Any], root: Path, manifest: dict[str, Any], files: dict[str, bytes], tmp: Path
) -> list[str]:
    from winnow_client.dataset import decode
    from winnow_client.export.stats import decode_image

    version = dump["codebase_version"]
    provenance = _provenance(root, version)
    ids = [p["episode_id"] for p in provenance]
    keep = {e["episode_id"]: [int(x) for x in e["keep"]] for e in manifest["entries"]}
    source: dict[str, Any] = {}
    for eid in ids:
        path = tmp / f"{eid}.mcap"
        path.write_bytes(files[eid])
        times, acts, obs, _ = decode(path, "/action", "/observation/state")
        source[eid] = (times, acts, obs)
    frames_by_time = {eid: dict(f) for eid, (_, f) in zip(files, _episodes(), strict=True)}
    camera = dump["camera_keys"][0]
    worst = {"action": 0.0, "state": 0.0, "timestamp": 0.0, "image": 0.0}
    for row in dump["frames"]:
        eid = ids[row["episode_index"]]
        times, acts, obs = source[eid]
        k0, _ = keep[eid]
        i = k0 + row["frame_index"]
        worst["action"] = max(
            worst["action"], float(np.abs(np.float32(acts[i]) - row["action"]).max())
        )
        worst["state"] = max(
            worst["state"], float(np.abs(np.float32(obs[i]) - row["observation.state"]).max())
        )
        worst["timestamp"] = max(
            worst["timestamp"], abs((times[i] - times[k0]) / 1e9 - row["timestamp"])
        )
        pixels = decode_image(frames_by_time[eid][int(times[i])]).astype(np.float64) / 255.0
        mean = pixels.reshape(-1, 3).mean(axis=0)
        worst["image"] = max(worst["image"], float(np.abs(mean - row[camera]["mean"]).max()))
    lengths = {eid: keep[eid][1] - keep[eid][0] for eid in ids}
    every_a = np.concatenate([np.float32(source[e][1][keep[e][0] : keep[e][1]]) for e in ids])
    every_s = np.concatenate([np.float32(source[e][2][keep[e][0] : keep[e][1]]) for e in ids])
    stat_err = 0.0
    for key, values in (("action", every_a), ("observation.state", every_s)):
        s = dump["stats"][key]
        for name, want in (
            ("mean", values.mean(0)),
            ("std", values.std(0)),
            ("min", values.min(0)),
            ("max", values.max(0)),
        ):
            stat_err = max(stat_err, float(np.abs(np.asarray(s[name]) - want).max()))
    problems = []
    if dump["num_episodes"] != len(ids) or dump["num_frames"] != sum(lengths.values()):
        want = f"want {len(ids)} / {sum(lengths.values())}"
        problems.append(f"{dump['num_episodes']} episodes / {dump['num_frames']} frames, {want}")
    limits = {"action": 1e-6, "state": 1e-6, "timestamp": 1e-6, "image": 2 / 255}
    problems += [f"{k}: off by {v:.3g}" for k, v in worst.items() if v > limits[k]]
    if stat_err > 1e-5:
        problems.append(f"stats off by {stat_err:.3g}")
    lo, hi = (int(x) for x in dump["splits"]["validation"].split(":"))
    train_robots = {p["robot_id"] for p in provenance[:lo]}
    val_robots = {p["robot_id"] for p in provenance[lo:hi]}
    if train_robots & val_robots or not val_robots:
        problems.append(f"robots on both sides of the split: {train_robots & val_robots}")
    print(
        f"  LeRobot {dump['lerobot']} read {version}: {dump['num_episodes']} episodes, "
        f"{dump['num_frames']} frames at {dump['fps']} fps, splits {dump['splits']}, "
        f"camera {camera}"
    )
    print(
        "  largest differences from the source MCAP files: "
        + ", ".join(f"{k} {v:.2g}" for k, v in worst.items())
        + f", stats {stat_err:.2g}; robots {sorted(train_robots)} train, "
        + f"{sorted(val_robots)} validation"
    )
    return problems


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--venvs", default=os.environ.get("WINNOW_READERS_DIR", "/tmp/winnow-readers"))
    args = ap.parse_args()
    root = Path(args.venvs)
    root.mkdir(parents=True, exist_ok=True)
    pythons = {v: _venv(root, r) for v, r in READERS.items()}
    failed = False
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        roots, manifest, files = _export(tmp)
        repeats = len(manifest["entries"]) - len({e["episode_id"] for e in manifest["entries"]})
        n = len(manifest["entries"])
        print(f"manifest {manifest['id']}: {n} entries, {repeats} repeats, trimmed")
        for fmt, version in (("lerobot-v3", "v3.0"), ("lerobot-v2.1", "v2.1")):
            out = tmp / f"{fmt}.json"
            env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}
            subprocess.run(
                [str(pythons[version]), str(HERE / "dump_lerobot.py"), str(roots[fmt]), str(out)],
                check=True,
                env=env,
            )
            problems = _compare(json.loads(out.read_text()), roots[fmt], manifest, files, tmp)
            for p in problems:
                print(f"  MISMATCH {fmt}: {p}")
            failed |= bool(problems)
    print(
        "FAILED"
        if failed
        else "OK: both LeRobot readers load the exports and their values are the source's"
    )
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
