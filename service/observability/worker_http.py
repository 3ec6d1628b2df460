"""A worker's own `/metrics` and `/health` on a small HTTP server (`winnow worker --metrics-port`).

Workers are separate processes, often on other machines, so each answers for itself: what it
has done (Prometheus counters) and whether its loop is alive (health is 503 once the loop has
not polled for three poll-or-lease intervals, e.g. when a scorer hangs).
"""

from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

from service.observability.metrics import SCORING_BUCKETS


class WorkerMetrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.jobs = Counter(
            "winnow_worker_jobs",
            "Jobs this worker finished, by outcome (ok, failed, lease_lost).",
            ["outcome"],
            registry=self.registry,
        )
        self.job_seconds = Histogram(
            "winnow_worker_job_seconds",
            "Time this worker spent on each job, from claim to finish (jobs claimed together "
            "share their batch's time evenly).",
            buckets=SCORING_BUCKETS,
            registry=self.registry,
        )
        self.last_poll = Gauge(
            "winnow_worker_last_poll_timestamp_seconds",
            "When the worker loop last looked for a job (Unix time).",
            registry=self.registry,
        )
        self.busy = Gauge(
            "winnow_worker_busy", "1 while a job is being scored.", registry=self.registry
        )
        self._polled = time.monotonic()

    def polled(self) -> None:
        self._polled = time.monotonic()
        self.last_poll.set_to_current_time()

    def since_poll(self) -> float:
        return time.monotonic() - self._polled


def serve(
    metrics: WorkerMetrics, host: str, port: int, stale_after_s: float
) -> ThreadingHTTPServer:
    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            if self.path == "/metrics":
                self._send(200, generate_latest(metrics.registry), "text/plain; version=0.0.4")
            elif self.path == "/health":
                age = metrics.since_poll()
                ok = age < stale_after_s
                body = {"status": "ok" if ok else "stalled", "since_last_poll_s": round(age, 3)}
                self._send(200 if ok else 503, json.dumps(body).encode(), "application/json")
            else:
                self._send(404, b'{"error": "not found"}', "application/json")

        def _send(self, status: int, body: bytes, media_type: str) -> None:
            self.send_response(status)
            self.send_header("Content-Type", media_type)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, format: str, *args: object) -> None:
            pass  # scrapes every few seconds would drown the worker's log

    server = ThreadingHTTPServer((host, port), Handler)
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, name="worker-http", daemon=True).start()
    return server
