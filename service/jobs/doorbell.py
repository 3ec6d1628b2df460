"""A doorbell from the API to the quality workers `winnow serve` started beside it.

An idle worker looks for jobs every `poll_seconds` (0.5 s by default): an upload waited up to
that long before any worker looked at it, and a worker keeping up with batches of uploads
spent a quarter of its time asleep while jobs were waiting (`bench/ingest_rate.py`). So the
API rings after each commit that queued jobs: one byte down a pipe to each worker it started,
which wakes at once. The poll stays, for workers started on their own (other hosts, `winnow
worker`) and for jobs queued by other processes: the bell only makes the common case fast.

A full pipe means the worker was rung already; a closed one means it is gone (the supervisor
gives its successor a new pipe). Neither is an error, and ringing never blocks a request.
"""

from __future__ import annotations

import contextlib
import os
import threading

from sqlalchemy import event
from sqlalchemy.orm import Session

ENV = "WINNOW_DOORBELL_FD"
_RUNG = "winnow_doorbell"  # Session.info key: this transaction queued jobs

_bells: set[int] = set()  # write ends of the pipes to this process's workers
_lock = threading.Lock()
_listening = False
_turn = 0  # which worker the next ring starts with


def new_pipe() -> tuple[int, int]:
    """(read end for a worker to inherit, write end kept here, non-blocking)."""
    read, write = os.pipe()
    os.set_blocking(write, False)
    return read, write


def attach(write_fd: int) -> None:
    """Ring this pipe from now on; the first one hooks the commits that queue jobs."""
    global _listening
    with _lock:
        _bells.add(write_fd)
        if not _listening:
            event.listen(Session, "after_commit", _after_commit)
            _listening = True


def detach(write_fd: int) -> None:
    with _lock:
        _bells.discard(write_fd)
    with contextlib.suppress(OSError):  # closed already
        os.close(write_fd)


def queued(session: Session, jobs: int = 1) -> None:
    """This transaction queues `jobs` jobs: ring once it commits (a no-op without workers)."""
    if _bells:
        session.info[_RUNG] = session.info.get(_RUNG, 0) + jobs


def _after_commit(session: Session) -> None:
    jobs = session.info.pop(_RUNG, 0)
    if jobs:
        ring(jobs)


def ring(jobs: int | None = None) -> None:
    """Wake as many workers as there are new jobs (all of them without a count), taking
    turns: waking every worker for one job cost each of the others a look at the queue, and
    on 2 cores those looks slowed the uploads (`bench/ingest_rate.py`)."""
    global _turn
    with _lock:
        bells = sorted(_bells)
        n = len(bells) if jobs is None else min(jobs, len(bells))
        start, _turn = _turn, _turn + n
    for k in range(n):
        fd = bells[(start + k) % len(bells)]
        try:
            os.write(fd, b"\0")
        except BlockingIOError:
            pass  # the pipe is full: the worker has been rung and not yet looked
        except OSError:
            pass  # the worker is gone; the supervisor replaces it and its pipe


def listen(read_fd: int, wake: threading.Event) -> threading.Thread:
    """In a worker: set `wake` whenever the API rings; stops when the API closes the pipe."""

    def run() -> None:
        while True:
            try:
                data = os.read(read_fd, 4096)
            except OSError:
                return
            if not data:
                return  # the API is gone: the poll (and the parent watch) take over
            wake.set()

    thread = threading.Thread(target=run, name="doorbell", daemon=True)
    thread.start()
    return thread
