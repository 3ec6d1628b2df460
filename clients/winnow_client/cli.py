"""`winnow-client`: upload robot logs, fetch mixes, list flagged episodes, print reports, review.

The server and key come from --url/--key or WINNOW_URL/WINNOW_API_KEY. Errors print the
server's message and exit 1; usage errors exit 2.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from winnow_client.client import WinnowClient
from winnow_client.errors import WinnowAPIError
from winnow_client.models import EPISODE_FIELDS
from winnow_client.uploader import Record, Uploader, as_json, describe, find_files, watch


class Progress:
    """Bytes and files, with tqdm when it is installed, else one line every few percent."""

    def __init__(self, total_bytes: int, files: int, enabled: bool) -> None:
        self.total, self.files, self.done_files, self.sent = total_bytes, files, 0, 0
        self._lock = threading.Lock()
        self._bar: Any = None
        self._last = -1
        self.enabled = enabled
        if enabled:
            try:
                from tqdm import tqdm

                self._bar = tqdm(
                    total=total_bytes, unit="B", unit_scale=True, unit_divisor=1024, file=sys.stderr
                )
            except ImportError:
                self._bar = None

    def add_bytes(self, n: int) -> None:
        with self._lock:
            self.sent += n
            if self._bar is not None:
                self._bar.update(n)
            elif self.enabled and self.total:
                pct = int(100 * self.sent / self.total)
                if pct // 5 != self._last // 5:
                    self._last = pct
                    print(
                        f"  {pct:3d}%  {_size(self.sent)} of {_size(self.total)}", file=sys.stderr
                    )

    def file_done(self, _outcome: object = None) -> None:
        with self._lock:
            self.done_files += 1
            if self._bar is not None:
                self._bar.set_postfix_str(f"{self.done_files}/{self.files} files")
            elif self.enabled:
                print(f"  {self.done_files}/{self.files} files", file=sys.stderr)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


def _client(args: argparse.Namespace) -> WinnowClient:
    url = args.url or os.environ.get("WINNOW_URL") or "http://127.0.0.1:8000"
    key = args.key or os.environ.get("WINNOW_API_KEY")
    if not key:
        raise SystemExit("error: give --key or set WINNOW_API_KEY")
    return WinnowClient(url, key)


def _write(data: Any, out: str | None, fmt: str) -> None:
    if fmt == "ndjson":
        lines: Iterator[str] = (json.dumps(x) for x in data)
        text = "\n".join(lines) + "\n"
    else:
        text = json.dumps(data, indent=2) + "\n"
    if out:
        Path(out).write_text(text)
    else:
        sys.stdout.write(text)


def cmd_upload(args: argparse.Namespace) -> int:
    paths = [Path(p) for p in args.paths]
    missing = [p for p in paths if not p.exists()]
    if missing:
        raise SystemExit(f"error: no such file or folder: {', '.join(map(str, missing))}")
    record_path = Path(args.record) if args.record else _default_record(paths)
    meta = {k: getattr(args, k) for k in EPISODE_FIELDS}
    if args.accept_truncated:
        meta["accept_truncated"] = "true"
    with _client(args) as c:
        if args.watch:
            if len(paths) != 1 or not paths[0].is_dir():
                raise SystemExit("error: --watch takes one folder")
            up = Uploader(
                c,
                Record(record_path),
                metadata=meta,
                chunk_size=args.chunk_mib << 20,
                resend=args.resend,
            )
            print(f"watching {paths[0]} (record: {record_path}); Ctrl-C stops", file=sys.stderr)
            try:
                summary = watch(
                    paths[0],
                    up,
                    settle_s=args.settle,
                    max_uploads=args.max_uploads,
                    stop_after_s=args.stop_after,
                    report=lambda o: print(in_cli_words(describe(o), args.flags), flush=True),
                )
            except KeyboardInterrupt:
                return 0
        else:
            files = find_files(paths)
            progress = Progress(sum(map(_bytes_in, files)), len(files), args.progress)
            up = Uploader(
                c,
                Record(record_path),
                metadata=meta,
                chunk_size=args.chunk_mib << 20,
                on_bytes=progress.add_bytes,
                on_file=progress.file_done,
                resend=args.resend,
            )
            try:
                summary = up.run(files, concurrency=args.concurrency)
            finally:
                progress.close()
            for o in summary.outcomes:
                print(in_cli_words(describe(o), args.flags))
    if args.json:
        _write(as_json(summary), args.json, "json")
    for line in summary.lines():
        print(in_cli_words(line, args.flags))
    return 1 if summary.count("failed") else 0


def _bytes_in(path: Path) -> int:
    """A file's size; a bag folder's, its files' (what will be read to send it)."""
    if path.is_dir():
        return sum(q.stat().st_size for q in path.iterdir() if q.is_file())
    return path.stat().st_size


def _default_record(paths: list[Path]) -> Path:
    base = paths[0] if paths[0].is_dir() else paths[0].parent
    return base / ".winnow-uploads.json"


def cmd_mix(args: argparse.Namespace) -> int:
    params = {
        "strategy": args.strategy,
        "T": args.T,
        "n": args.n,
        "seed": args.seed,
        "datasets": args.datasets,
        "max_epochs": args.max_epochs,
    }
    with _client(args) as c:
        m = c.mix(**params)
    if args.out or args.format == "ndjson":
        head = {k: v for k, v in m.items() if k != "entries"}
        _write(
            [head, *m["entries"]] if args.format == "ndjson" else m.to_dict(),
            args.out,
            args.format,
        )
    if not args.out:
        print(f"{'dataset':24} {'weight':>8} {'entries':>8} {'eligible':>9} {'repeats':>8}")
        for name, d in m["datasets"].items():
            print(
                f"{name:24} {d['weight']:8.3f} {d['count']:8d} {d['eligible']:9d} {d['repeats']:8d}"
            )
        for w in m["warnings"]:
            print(f"warning: {w}")
        print(f"manifest {m['id']}: {m['n']} entries")
    return 0


def cmd_flagged(args: argparse.Namespace) -> int:
    with _client(args) as c:
        items = list(
            c.episodes(
                flagged=True, dataset=args.dataset, reason=args.reason, sort="quality", limit=500
            )
        )
    if args.out or args.format == "ndjson":
        _write(items, args.out, args.format)
        if args.out:
            print(f"{len(items)} flagged episodes written to {args.out}")
        return 0
    print(f"{'episode':34} {'dataset':18} {'quality':>8}  {'verdict':8} reasons")
    for e in items:
        metric = e["metrics"].get("quality")
        q = metric["value"] if metric is not None else None
        reasons = ",".join(f["reason"] for f in e["flags"])
        quality = f"{q:8.3f}" if q is not None else f"{'-':>8}"
        verdict = e.get("verdict") or "-"
        print(f"{e['id']:34} {e['dataset']:18} {quality}  {verdict:8} {reasons}")
    reviewed = sum(1 for e in items if e.get("verdict"))
    print(f"{len(items)} flagged, {reviewed} of them reviewed (a verdict overrides the flags)")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    with _client(args) as c:
        if args.format == "json":
            _write(c.report(args.dataset), args.out, "json")
        else:
            text = c.report_text(args.dataset)
            if args.out:
                Path(args.out).write_text(text)
            else:
                sys.stdout.write(text)
    return 0


def cmd_review(args: argparse.Namespace) -> int:
    with _client(args) as c:
        r = c.review(args.episode_id, args.verdict, args.note)
    print(f"{r['episode_id']}: {r['verdict']} (was {r['previous'] or 'unreviewed'})")
    return 0


def cmd_edit(args: argparse.Namespace) -> int:
    labels: dict[str, Any] = {
        k: getattr(args, k) for k in ("dataset", "task", "embodiment", "robot_id", "operator")
    }
    labels = {k: v for k, v in labels.items() if v is not None}
    if args.success is not None:
        labels["success"] = {"true": True, "false": False, "unknown": None}[args.success]
    if not labels:
        raise SystemExit("error: name a label to change (--dataset, --task, --success, ...)")
    with _client(args) as c:
        e = c.edit(args.episode_id, note=args.note, **labels)
    now: dict[str, Any] = dict(e)
    shown = ", ".join(f"{k}={now[k]!r}" for k in labels)
    print(f"{e['id']}: {shown}")
    return 0


def cmd_split(args: argparse.Namespace) -> int:
    """Offline: a session recording -> one MCAP per episode its marks delimit."""
    from winnow_client.split import SplitError, split

    src = Path(args.file)
    if not src.is_file():
        raise SystemExit(f"error: no such file: {src}")
    out = Path(args.out) if args.out else src.with_name(src.stem + "_episodes")
    try:
        done = split(src, args.topic, out, field=args.field, mode=args.mode)
    except SplitError as exc:
        raise SystemExit(f"error: {exc}") from None
    except Exception as exc:  # not MCAP, a mark that does not decode, ...: say so
        raise SystemExit(f"error: {src} cannot be split: {exc}") from None
    first = done[0][1].start_ns if done else 0
    for path, span in done:
        a, b = (span.start_ns - first) / 1e9, (span.end_ns - first) / 1e9
        print(f"{path}  {a:.2f}-{b:.2f} s ({b - a:.2f} s)")
    print(f"{len(done)} episodes in {out}; upload them with `winnow-client upload {out}`")
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    """Offline: no server, no key."""
    import tempfile

    from winnow_client.inspect import inspect, inspect_bag, render
    from winnow_client.rosbag2 import BagError, is_bag

    path = Path(args.file)
    if path.is_dir() and is_bag(path):
        try:
            with tempfile.TemporaryDirectory(prefix="winnow-inspect-") as scratch:
                report = inspect_bag(path, Path(scratch))
        except BagError as exc:
            raise SystemExit(f"error: {exc}") from None
    elif not path.is_file():
        raise SystemExit(f"error: no such file or rosbag2 bag folder: {path}")
    else:
        try:
            report = inspect(path)
        except Exception as exc:  # not MCAP, truncated, ...: say so, no traceback
            raise SystemExit(f"error: {path} cannot be read as MCAP: {exc}") from None
    if args.json:
        print(json.dumps(report, indent=2, allow_nan=False))
    else:
        sys.stdout.write(render(report))
    return 0


def cmd_convert_lerobot(args: argparse.Namespace) -> int:
    from winnow_client.lerobot import convert

    try:
        files = convert(Path(args.root), Path(args.out), dataset=args.dataset)
    except (ValueError, FileNotFoundError) as exc:  # not a dataset it can read: say why
        raise SystemExit(f"error: {exc}") from None
    print(f"wrote {len(files)} episodes to {args.out}; upload them with `winnow-client upload`")
    return 0


def _export_options(args: argparse.Namespace) -> dict[str, Any]:
    options: dict[str, Any] = {"trim": args.trim}
    if args.fps is not None:
        options["fps"] = args.fps
    if args.validation:
        options.update(validation=args.validation, split_by=args.split_by)
    if args.cameras is not None:
        options["cameras"] = [c for c in args.cameras.split(",") if c]
    return options


def _say_report(report: dict[str, Any]) -> None:
    print(
        f"{report['episodes']} episodes, {report['frames']} frames at {report['fps']:g} Hz; "
        f"features: {', '.join(report['features'])}",
        file=sys.stderr,
    )
    for s in report.get("skipped", []):
        print(f"  skipped {s['episode']}: {s['reason']}", file=sys.stderr)
    for u in report.get("unaligned", []):
        print(f"  {u['episode']}: {u['stream']} left out: {u['reason']}", file=sys.stderr)
    for w in report.get("warnings", []):
        print(f"  warning: {w}", file=sys.stderr)


def cmd_export(args: argparse.Namespace) -> int:
    """Start (or find) the export, follow it to the end, download and unpack it."""
    import tarfile

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    deadline = time.monotonic() + args.timeout
    with _client(args) as c:
        export = c.start_export(args.mix_id, args.format, **_export_options(args))
        last = -1
        while export["state"] in ("queued", "running"):
            done, total = export["progress"]["done"], export["progress"]["total"]
            if args.progress and done != last and total:
                print(f"  {done}/{total} episodes written", file=sys.stderr)
                last = done
            if time.monotonic() > deadline:
                raise SystemExit(
                    f"error: export {export['id']} still {export['state']} after {args.timeout:g} s"
                )
            time.sleep(1.0)
            export = c.export(export["id"])
        if export["state"] != "done":
            raise SystemExit(f"error: export {export['id']} failed: {export.get('error')}")
        tar = out / f"{export['mix_id'][:12]}-{export['format']}.tar"
        bar = Progress(int(export["size_bytes"]), 1, enabled=args.progress)
        sent = [0]

        def on_bytes(have: int, _total: int) -> None:
            bar.add_bytes(have - sent[0])
            sent[0] = have

        c.download_export(export, tar, on_bytes)
        bar.close()
    with tarfile.open(tar) as t:
        t.extractall(out, filter="data")
    _say_report(export["report"])
    print(f"wrote {out / tar.stem} (sha256 {export['sha256']})")
    return 0


def cmd_convert(args: argparse.Namespace) -> int:
    """Local MCAP files -> a LeRobot / robomimic dataset, with the writer the server uses."""
    from winnow_client.export import Options, write
    from winnow_client.export.local import Order, planned

    src = Path(args.src)
    if not src.exists():
        raise SystemExit(f"error: {src} does not exist")
    files = sorted(src.rglob("*.mcap")) if src.is_dir() else [src]
    if not files:
        raise SystemExit(f"error: no .mcap files in {src}")
    if args.action_topic == args.observation_topic and (
        args.action_field != args.observation_field or args.action_drop != args.observation_drop
    ):
        raise SystemExit(
            f"error: actions and observations read one topic ({args.action_topic}): give them "
            "the same field and drops, or map another topic"
        )
    try:
        order = Order()  # the first episode read pins it; the writer names the features
        options = Options(args.format, fps=args.fps, validation=args.validation, names=order.names)
        report = write(
            planned(
                files,
                order=order,
                action_topic=args.action_topic,
                observation_topic=args.observation_topic,
                task=args.task,
                clock=args.clock,
                fields={
                    args.action_topic: args.action_field,
                    args.observation_topic: args.observation_field,
                },
                drop={
                    args.action_topic: args.action_drop,
                    args.observation_topic: args.observation_drop,
                },
            ),
            Path(args.out),
            options,
        )
    except (ValueError, ImportError) as exc:
        raise SystemExit(f"error: {exc}") from None
    said = report.as_dict()
    _say_report(said)
    if not said["episodes"] and said.get("skipped"):
        # Every file refused (a field or topic that none has): no dataset to speak of.
        first = said["skipped"][0]
        raise SystemExit(f"error: no episode converted; {first['episode']}: {first['reason']}")
    print(f"wrote {args.out}")
    return 0


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="winnow-client", description=__doc__)
    ap.add_argument("--url", help="server (default WINNOW_URL or http://127.0.0.1:8000)")
    ap.add_argument("--key", help="API key (default WINNOW_API_KEY)")
    sub = ap.add_subparsers(dest="command", required=True)

    u = sub.add_parser("upload", help="upload MCAP files or whole folders, resumably")
    u.add_argument("paths", nargs="+")
    for name in EPISODE_FIELDS:
        u.add_argument(f"--{name.replace('_', '-')}", dest=name, help=f"episode {name}")
    u.add_argument(
        "--accept-truncated",
        action="store_true",
        help="score files that end before their Footer (a recorder that crashed) from their "
        "whole records, flagged truncated_file, instead of having them refused",
    )
    u.add_argument(
        "--resend",
        action="store_true",
        help="send files the record says were uploaded to this server and it no longer holds "
        "(deleted there, or the server was reset); by default they are reported, not sent",
    )
    u.add_argument("--concurrency", type=int, default=4)
    u.add_argument("--chunk-mib", type=int, default=8, help="resumable upload chunk size")
    u.add_argument("--record", help="resume record (default <folder>/.winnow-uploads.json)")
    u.add_argument("--no-progress", dest="progress", action="store_false")
    u.add_argument("--json", metavar="FILE", help="also write the summary as JSON")
    u.add_argument("--watch", action="store_true", help="keep uploading new files in a folder")
    u.add_argument("--settle", type=float, default=2.0, help="--watch: seconds a file must rest")
    u.add_argument("--max-uploads", type=int, help="--watch: stop after this many files")
    u.add_argument("--stop-after", type=float, help="--watch: stop after this many seconds")
    u.set_defaults(fn=cmd_upload)

    m = sub.add_parser("mix", help="fetch a sample manifest")
    m.add_argument("--strategy", default="temperature")
    m.add_argument("-T", "--T", dest="T", default="0.5")
    m.add_argument("-n", "--n", dest="n", type=int, default=1000)
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--datasets")
    m.add_argument("--max-epochs", type=float)
    m.add_argument("-o", "--out")
    m.add_argument("--format", choices=["json", "ndjson"], default="json")
    m.set_defaults(fn=cmd_mix)

    f = sub.add_parser("flagged", help="list flagged episodes, worst quality first")
    f.add_argument("--dataset")
    f.add_argument("--reason")
    f.add_argument("-o", "--out")
    f.add_argument("--format", choices=["json", "ndjson"], default="json")
    f.set_defaults(fn=cmd_flagged)

    r = sub.add_parser("report", help="a dataset's quality report")
    r.add_argument("dataset")
    r.add_argument("--format", choices=["text", "json"], default="text")
    r.add_argument("-o", "--out")
    r.set_defaults(fn=cmd_report)

    v = sub.add_parser("review", help="keep or drop an episode")
    v.add_argument("episode_id")
    v.add_argument("verdict", choices=["keep", "drop"])
    v.add_argument("--note", default="")
    v.set_defaults(fn=cmd_review)
    e = sub.add_parser("edit", help="correct an episode's labels (recorded with --note)")
    e.add_argument("episode_id")
    for name in ("dataset", "task", "embodiment", "robot_id", "operator"):
        e.add_argument(f"--{name.replace('_', '-')}", dest=name)
    e.add_argument("--success", choices=["true", "false", "unknown"])
    e.add_argument("--note", default="", help="why: kept with the change")
    e.set_defaults(fn=cmd_edit)
    sp = sub.add_parser(
        "split", help="cut a session recording into episodes at a topic's marks (offline)"
    )
    sp.add_argument("file", help="the session's MCAP file")
    sp.add_argument("--topic", required=True, help="the topic that marks episodes")
    sp.add_argument("--field", help="the mark's field (default: `data`, or none)")
    sp.add_argument(
        "--mode",
        choices=["auto", "level", "start"],
        default="auto",
        help="level: episodes while the mark reads true; start: each mark (or change of its "
        "value) starts one; auto: level when every mark reads as true or false",
    )
    sp.add_argument("--out", help="the folder to write to (default: <file>_episodes)")
    sp.set_defaults(fn=cmd_split)
    i = sub.add_parser(
        "inspect", help="what an MCAP file holds and the dataset config to score it (offline)"
    )
    i.add_argument("file", help="an MCAP file, or a rosbag2 bag folder (read as one episode)")
    i.add_argument("--json", action="store_true", help="the report as JSON")
    i.set_defaults(fn=cmd_inspect)

    c = sub.add_parser("convert-lerobot", help="LeRobot dataset on disk -> one MCAP per episode")
    c.add_argument("root", help="the dataset folder (with meta/ and data/)")
    c.add_argument("out", help="where to write the MCAP files")
    c.add_argument("--dataset", help="Winnow dataset name (default: the folder's name)")
    c.set_defaults(fn=cmd_convert_lerobot)
    x = sub.add_parser("export", help="a stored mix as a LeRobot / robomimic dataset, downloaded")
    x.add_argument("mix_id")
    x.add_argument("--format", choices=["lerobot-v3", "lerobot-v2.1", "hdf5"], default="lerobot-v3")
    x.add_argument("--out", required=True, help="folder to unpack it into")
    x.add_argument("--no-trim", dest="trim", action="store_false", help="keep idle heads/tails")
    x.add_argument("--fps", type=int, help="resample every stream to this rate")
    x.add_argument("--validation", type=float, default=0.0, help="fraction held out")
    x.add_argument("--split-by", default="robot_id", help="no group of this key on both sides")
    x.add_argument("--cameras", help="camera topics, comma-separated ('' for none)")
    x.add_argument("--timeout", type=float, default=3600.0, help="seconds to wait for the job")
    x.add_argument("--no-progress", dest="progress", action="store_false")
    x.set_defaults(fn=cmd_export)

    cv = sub.add_parser("convert", help="local MCAP files -> LeRobot / robomimic (no server)")
    cv.add_argument("direction", choices=["mcap-to-lerobot"])
    cv.add_argument("src", help="an MCAP file or a folder of them")
    cv.add_argument("--out", required=True)
    cv.add_argument(
        "--format", choices=["lerobot-v3", "lerobot-v2.1", "hdf5"], default="lerobot-v3"
    )
    cv.add_argument("--fps", type=int)
    cv.add_argument("--validation", type=float, default=0.0)
    cv.add_argument("--action-topic", default="/action")
    cv.add_argument("--observation-topic", default="/observation/state")
    for role in ("action", "observation"):
        cv.add_argument(
            f"--{role}-field",
            help=f"the field each {role} message is read from (`velocity`, `pose.position`), "
            f"as a dataset's {role}_field does (default: the type's well-known default, or "
            "every numeric field)",
        )
        cv.add_argument(
            f"--{role}-drop",
            action="append",
            default=[],
            metavar="NAME",
            help=f"leave this {role} dimension out, by name (again for more), as a dataset's "
            f"{role}_drop does",
        )
    cv.add_argument("--task", help="the task of every episode (default: each file's metadata)")
    cv.add_argument(
        "--clock",
        help="time steps by publish_time or a time field such as header.stamp, as a dataset's "
        "action_clock does (default: each message's log time)",
    )
    cv.set_defaults(fn=cmd_convert)

    for command in sub.choices.values():  # what in_cli_words may name, per command
        command.set_defaults(flags=frozenset(command._option_string_actions))
    return ap


_QUERY = re.compile(r"\?([a-z_]+)=(\.\.\.|true\b)?")


def in_cli_words(message: str, flags: frozenset[str]) -> str:
    """The server's errors name query parameters (`?dataset=...`); at the command line the
    same thing is a flag (`--dataset ...`) where this command has one; `?name=true` is a
    switch (`--name`)."""

    def flag(m: re.Match[str]) -> str:
        name = "--" + m.group(1).replace("_", "-")
        if name not in flags:
            return m.group(0)
        return f"{name} ..." if m.group(2) == "..." else name

    return _QUERY.sub(flag, message)


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    fn: Callable[[argparse.Namespace], int] = args.fn
    try:
        return fn(args)
    except WinnowAPIError as exc:
        print(f"error: {in_cli_words(str(exc), args.flags)}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
