"""A scorer that blocks mid-job, so a test can kill the worker while it holds a lease.

Loaded by a worker subprocess through WINNOW_SCORERS=tests.slow_scorer:SLOW. It announces
that it started by creating `$WINNOW_TEST_MARKER`, then waits (bounded) for a release file.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from service.mcapio.decode import DecodedEpisode
from service.scoring.registry import Context, Scorer, ScoreResult


def _block(_: DecodedEpisode, __: Context) -> ScoreResult:
    marker = Path(os.environ["WINNOW_TEST_MARKER"])
    marker.write_text(str(os.getpid()))
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not marker.with_suffix(".release").exists():
        time.sleep(0.05)
    return ScoreResult(metrics={"slow": 1.0})


SLOW = Scorer(name="slow", version="test", score=_block)
