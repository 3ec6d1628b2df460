"""The `winnow` command: serve, worker, migrate, keys, demo."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from service.config import ENV_PREFIX, Settings

if TYPE_CHECKING:
    from service.runtime import Runtime

ADMIN_KEY_FILE = "admin.key"
PARENT_PID_ENV = "WINNOW_SUPERVISOR_PID"


def _exit_on_signal(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def _watch_parent(halt: Callable[[], None]) -> None:
    """A supervised worker exits when `winnow serve` is gone, even if it was SIGKILLed."""
    expected = os.environ.get(PARENT_PID_ENV)
    if not expected:
        return

    def watch() -> None:
        while str(os.getppid()) == expected:
            time.sleep(1.0)  # a check each second, not a wait for anything in particular
        halt()

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _settings(args: argparse.Namespace) -> Settings:
    overrides = {
        name: getattr(args, name, None)
        for name in ("data_dir", "host", "port", "workers", "database_url")
    }
    return Settings.from_env(**overrides)


def _logging(settings: Settings) -> None:
    logging.basicConfig(
        level=settings.log_level.upper(),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if settings.log_level.lower() != "debug":
        logging.getLogger("alembic").setLevel(logging.WARNING)


def _ensure_admin_key(settings: Settings) -> Path | None:
    """On a fresh install with no admin key, make one and keep it in a 0600 file."""
    from service.auth import repository
    from service.db.engine import transaction

    with _prepared(settings) as rt, transaction(rt.factory) as s:
        if repository.has_admin(s):
            return None
        _row, token = repository.create(s, "admin", "first admin (winnow serve)")
    path = settings.data_dir / ADMIN_KEY_FILE
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(token + "\n")
    return path


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from service.app import create_app
    from service.jobs.supervisor import Supervisor, worker_env

    settings = _settings(args)
    _logging(settings)
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    key_file = _ensure_admin_key(settings)
    if key_file is not None:
        print(f"winnow: created an admin API key in {key_file} (keep it secret)", flush=True)
    env = worker_env({f"{ENV_PREFIX}DATA_DIR": str(settings.data_dir.resolve())})
    if settings.database_url:
        env[f"{ENV_PREFIX}DATABASE_URL"] = settings.database_url
    env[PARENT_PID_ENV] = str(os.getpid())
    supervisor = Supervisor(settings.workers, env)
    # uvicorn re-raises the SIGTERM it caught once it has shut down; make that an exception
    # so the `finally` below still stops the workers instead of the process just dying.
    signal.signal(signal.SIGTERM, _exit_on_signal)
    supervisor.start()
    try:
        print(
            f"winnow: API on http://{settings.host}:{settings.port} (docs at /docs), "
            f"{settings.workers} quality workers",
            flush=True,
        )
        uvicorn.run(
            create_app(settings),
            host=settings.host,
            port=settings.port,
            log_level=settings.log_level,
            timeout_graceful_shutdown=10,
        )
    finally:
        supervisor.stop()
    return 0


def cmd_worker(args: argparse.Namespace) -> int:
    from service.jobs import doorbell
    from service.jobs.worker import Worker
    from service.runtime import Runtime
    from service.scoring.registry import load_scorers

    settings = _settings(args)
    _logging(settings)
    _need_database(settings)  # a worker on an empty database would wait for jobs forever
    rt = Runtime.open(settings)
    stop, wake = threading.Event(), threading.Event()

    def halt(*_: object) -> None:
        stop.set()
        wake.set()

    # SIGTERM lets the current job finish; its lease keeps it ours until then.
    signal.signal(signal.SIGTERM, halt)
    signal.signal(signal.SIGINT, halt)
    _watch_parent(halt)
    bell = os.environ.get(doorbell.ENV, "")
    if bell.isdigit():  # started by `winnow serve`: the API rings when it queues jobs
        doorbell.listen(int(bell), wake)
    metrics = server = None
    if args.metrics_port is not None:
        from service.observability import worker_http

        metrics = worker_http.WorkerMetrics()
        stale = 3 * max(settings.poll_seconds, settings.lease_seconds)
        server = worker_http.serve(metrics, args.metrics_host, args.metrics_port, stale)
    try:
        from service.mcapio.decode import preload

        preload()
        worker = Worker(
            settings, rt.factory, rt.blobs, load_scorers(settings.scorers), metrics=metrics
        )
        if args.once:
            outcome = worker.run_once()
            print("no job" if outcome is None else f"job {outcome.job_id}: ok={outcome.ok}")
        else:
            n = worker.run(until_empty=args.until_empty, stop=stop, wake=wake)
            if args.until_empty:
                print(f"ran {n} jobs; queue empty")
    finally:
        if server is not None:
            server.shutdown()
        rt.close()
    return 0


def cmd_migrate(args: argparse.Namespace) -> int:
    from service.db import migrate
    from service.db.engine import make_engine

    settings = _settings(args)
    engine = make_engine(settings.resolved_database_url)
    try:
        if args.downgrade:
            migrate.downgrade(engine, args.downgrade)
        else:
            migrate.upgrade(engine, args.revision)
        print(f"database at revision {migrate.current(engine)} (head {migrate.head()})")
    finally:
        engine.dispose()
    return 0


@contextmanager
def _prepared(settings: Settings) -> Iterator[Runtime]:
    """A migrated runtime for one command, closed afterwards."""
    from service.app import prepare
    from service.runtime import Runtime

    rt = Runtime.open(settings)
    try:
        prepare(rt)
        yield rt
    finally:
        rt.close()


def _missing_database(settings: Settings) -> str | None:
    """Why a command that works on the server's data cannot start here, or None. Opening a
    database that is not there would create an empty one: a key made in it is refused by the
    server, which reads another."""
    from sqlalchemy.engine import make_url

    from service.db import migrate
    from service.db.engine import make_engine

    url = settings.resolved_database_url
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite" and parsed.database not in (None, "", ":memory:"):
        path = Path(parsed.database or "")
        if not path.exists():
            return (
                f"no Winnow database at {path} (looked in the data directory "
                f"{settings.data_dir.resolve()}); run this where the server runs, or pass "
                f"--data-dir / set {ENV_PREFIX}DATA_DIR (or {ENV_PREFIX}DATABASE_URL) to the "
                "server's; `winnow migrate` creates a new one on purpose"
            )
    engine = make_engine(url)
    try:
        if migrate.current(engine) is None:
            return (
                f"the database at {parsed.render_as_string(hide_password=True)} has no Winnow "
                "tables; point at the server's, or run `winnow migrate` to set this one up"
            )
    except Exception as exc:  # unreachable server, bad credentials: say which
        return f"cannot open the database at {parsed.render_as_string(hide_password=True)}: {exc}"
    finally:
        engine.dispose()
    return None


def _need_database(settings: Settings) -> None:
    why = _missing_database(settings)
    if why is not None:
        print(f"error: {why}", file=sys.stderr)
        raise SystemExit(2)


def cmd_rescore(args: argparse.Namespace) -> int:
    from service.db.engine import transaction
    from service.jobs.queue import enqueue_rescore

    settings = _settings(args)
    _need_database(settings)
    with _prepared(settings) as rt, transaction(rt.factory) as s:
        n = enqueue_rescore(s, max_attempts=settings.max_attempts, dataset=args.dataset)
    where = f"dataset {args.dataset}" if args.dataset else "all datasets"
    print(f"queued {n} scoring jobs for {where}; workers pick them up")
    return 0


def cmd_keys(args: argparse.Namespace) -> int:
    from service.auth import repository
    from service.db.engine import transaction

    settings = _settings(args)
    _need_database(settings)
    with _prepared(settings) as rt, transaction(rt.factory) as s:
        if args.keys_cmd == "create":
            row, token = repository.create(s, args.role, args.name)
            print(token)
            print(f"created {row.role} key {row.id}; it is shown only once", file=sys.stderr)
        elif args.keys_cmd == "list":
            for k in repository.list_keys(s):
                state = f"revoked {k.revoked_at:%Y-%m-%d}" if k.revoked_at else "active"
                print(f"{k.id}  {k.role:8}  {state:18}  {k.name}")
        else:
            revoked = repository.revoke(s, args.key_id)
            if revoked is None:
                print(f"no key {args.key_id}", file=sys.stderr)
                return 1
            print(f"revoked {revoked.id}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from service.demo import run_demo

    settings = _settings(args)
    key = args.key or os.environ.get(f"{ENV_PREFIX}API_KEY")
    if not key:
        path = settings.data_dir / ADMIN_KEY_FILE
        if not path.exists():
            print(
                f"no API key: pass --key, set {ENV_PREFIX}API_KEY, or run `winnow serve` first "
                f"(it writes {path})",
                file=sys.stderr,
            )
            return 2
        key = path.read_text().strip()
    host = settings.host if settings.host not in ("", "0.0.0.0", "::") else "127.0.0.1"
    return run_demo(args.url or f"http://{host}:{settings.port}", key, wait_s=args.wait)


def cmd_sweep_blobs(args: argparse.Namespace) -> int:
    from service.storage.orphans import sweep

    settings = _settings(args)
    _need_database(settings)
    with _prepared(settings) as rt:
        done = sweep(rt, args.grace_seconds, dry_run=args.dry_run)
    verb = "would remove" if args.dry_run else "removed"
    print(
        f"checked {done.checked} blobs: {verb} {len(done.removed)} that no episode names, kept "
        f"{done.young} younger than {args.grace_seconds:g} s"
    )
    for sha in done.removed:
        print(f"  {sha}")
    return 0


def cmd_example(args: argparse.Namespace) -> int:
    from service.demo import example_episode

    path = Path(args.path)
    if path.exists() and not args.force:
        print(f"error: {path} exists (pass --force to replace it)", file=sys.stderr)
        return 2
    data = example_episode()
    path.write_bytes(data)
    print(
        f"wrote {path} ({len(data):,} bytes): 200 steps of dataset 'pick' (docs/mcap-convention.md)"
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="winnow", description="Streaming data curation for robot learning."
    )
    p.add_argument("--data-dir", type=Path, help=f"overrides {ENV_PREFIX}DATA_DIR")
    p.add_argument("--database-url", help=f"overrides {ENV_PREFIX}DATABASE_URL")
    sub = p.add_subparsers(dest="cmd", required=True)

    s = sub.add_parser("serve", help="run the API and its quality workers")
    s.add_argument("--host")
    s.add_argument("--port", type=int)
    s.add_argument("--workers", type=int, help="quality-worker processes (0: none)")
    s.set_defaults(fn=cmd_serve)

    w = sub.add_parser("worker", help="run one quality worker")
    w.add_argument("--until-empty", action="store_true", help="exit when no job is claimable")
    w.add_argument("--once", action="store_true", help="run at most one job")
    w.add_argument(
        "--metrics-port", type=int, help="serve this worker's /metrics and /health on this port"
    )
    w.add_argument("--metrics-host", default="127.0.0.1", help="address for --metrics-port")
    w.set_defaults(fn=cmd_worker)

    m = sub.add_parser("migrate", help="apply database migrations")
    m.add_argument("--revision", default="head")
    m.add_argument("--downgrade", metavar="REV", help="downgrade to REV instead")
    m.set_defaults(fn=cmd_migrate)

    r = sub.add_parser("rescore", help="re-score episodes with the current code and policy")
    r.add_argument("--dataset", help="only this dataset (default: all)")
    r.set_defaults(fn=cmd_rescore)

    k = sub.add_parser("keys", help="manage API keys")
    ksub = k.add_subparsers(dest="keys_cmd", required=True)
    kc = ksub.add_parser("create", help="create a key and print it")
    kc.add_argument("--role", required=True, choices=["robot", "trainer", "curator", "admin"])
    kc.add_argument("--name", default="")
    ksub.add_parser("list", help="list keys (never their secrets)")
    kr = ksub.add_parser("revoke", help="revoke a key by id")
    kr.add_argument("key_id")
    k.set_defaults(fn=cmd_keys)

    o = sub.add_parser("sweep-blobs", help="remove stored files no episode names (orphans)")
    o.add_argument(
        "--grace-seconds", type=float, default=3600.0, help="keep orphans younger than this"
    )
    o.add_argument("--dry-run", action="store_true", help="list them, remove nothing")
    o.set_defaults(fn=cmd_sweep_blobs)
    x = sub.add_parser("example", help="write a small example episode to try the API with")
    x.add_argument("path", nargs="?", default="episode.mcap")
    x.add_argument("--force", action="store_true", help="replace an existing file")
    x.set_defaults(fn=cmd_example)
    d = sub.add_parser("demo", help="upload synthetic episodes (some bad) to a running server")
    d.add_argument(
        "--url", help=f"server (default: http://127.0.0.1:{ENV_PREFIX}PORT, 8000 when unset)"
    )
    d.add_argument("--key", help=f"API key (default: {ENV_PREFIX}API_KEY or <data dir>/admin.key)")
    d.add_argument("--wait", type=float, default=60.0, help="seconds to wait for scoring")
    d.set_defaults(fn=cmd_demo)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    code: int = args.fn(args)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
