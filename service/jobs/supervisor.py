"""Run N worker processes beside the API (`winnow serve`), restarting any that die."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading

from service.jobs import doorbell

log = logging.getLogger("winnow.supervisor")


class Supervisor:
    def __init__(self, count: int, env: dict[str, str], check_every_s: float = 1.0) -> None:
        self.count = count
        self.env = env
        self.check_every_s = check_every_s
        self.procs: list[subprocess.Popen[bytes]] = []
        self._bells: dict[int, int] = {}  # worker pid -> the write end of its doorbell
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="supervisor", daemon=True)

    def _spawn(self) -> subprocess.Popen[bytes]:
        read, write = doorbell.new_pipe()
        try:
            proc = subprocess.Popen(
                [sys.executable, "-m", "service", "worker"],
                env={**self.env, doorbell.ENV: str(read)},
                pass_fds=(read,),
            )
        except BaseException:
            os.close(write)
            raise
        finally:
            os.close(read)  # the worker holds its copy
        doorbell.attach(write)
        self._bells[proc.pid] = write
        return proc

    def _forget(self, proc: subprocess.Popen[bytes]) -> None:
        write = self._bells.pop(proc.pid, None)
        if write is not None:
            doorbell.detach(write)

    def start(self) -> None:
        self.procs = [self._spawn() for _ in range(self.count)]
        log.info("started %d quality workers (pids %s)", self.count, [p.pid for p in self.procs])
        self._thread.start()

    def _watch(self) -> None:
        while not self._stop.wait(self.check_every_s):
            for i, proc in enumerate(self.procs):
                if proc.poll() is not None and not self._stop.is_set():
                    log.warning(
                        "worker pid %d exited with %s; restarting", proc.pid, proc.returncode
                    )
                    self._forget(proc)
                    self.procs[i] = self._spawn()

    def stop(self, timeout_s: float = 10.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        for proc in self.procs:
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs:
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            self._forget(proc)


def worker_env(overrides: dict[str, str]) -> dict[str, str]:
    env = dict(os.environ)
    env.update(overrides)
    return env
