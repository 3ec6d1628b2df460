"""Browser fixtures for the UI tests (registered by tests/conftest.py): Debian's Chromium
driven by Playwright, a signed-in page that records errors and off-origin requests, and the
demo scene the pages show.

`./dev.sh test` installs Chromium when it is missing and sets WINNOW_REQUIRE_BROWSER=1, so a
missing browser fails there instead of skipping. Each test saves a screenshot of every page it
visits under test-artifacts/ui/ for a person to look at.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from service.demo import upload_scene
from tests.conftest import ADMIN_KEY, Live

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
SHOTS = Path(
    os.environ.get("WINNOW_SCREENSHOTS", Path(__file__).parent.parent / "test-artifacts/ui")
)
# The flags the probe found necessary on this closed network (see the env notes).
ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
TIMEOUT_MS = 15_000


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    if not Path(CHROMIUM).exists():
        if os.environ.get("WINNOW_REQUIRE_BROWSER"):
            pytest.fail(f"Chromium not found at {CHROMIUM}")
        pytest.skip("Debian's chromium is not installed (./dev.sh test installs it)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


class UI:
    """A signed-in page plus the bookkeeping every test wants: errors and off-origin requests."""

    def __init__(self, page: Any, live: Live, name: str) -> None:
        self.page, self.live, self.name = page, live, name
        self.errors: list[str] = []
        self.foreign: list[str] = []
        page.set_default_timeout(TIMEOUT_MS)
        page.on("pageerror", lambda e: self.errors.append(str(e)))
        page.on(
            "console",
            lambda m: self.errors.append(m.text) if m.type == "error" else None,
        )
        page.on(
            "request",
            lambda r: (
                None
                if r.url.startswith((live.url, "blob:", "data:"))
                else self.foreign.append(r.url)
            ),
        )

    def go(self, route: str, wait_for: str) -> None:
        self.page.goto(f"{self.live.url}/ui/{route}")
        self.page.wait_for_selector(wait_for, state="attached")

    def shot(self, label: str, *, full_page: bool = True) -> None:
        SHOTS.mkdir(parents=True, exist_ok=True)
        path = str(SHOTS / f"{self.name}-{label}.png")
        self.page.screenshot(path=path, full_page=full_page)

    def sign_in(self, key: str) -> None:
        self.page.goto(f"{self.live.url}/ui/")
        self.page.fill("#api-key", key)
        self.page.click("#login button[type=submit]")
        self.page.wait_for_selector("main[data-page=datasets]")

    def check_clean(self) -> None:
        assert self.errors == [], self.errors
        assert self.foreign == [], f"requests left the service's origin: {self.foreign}"


@pytest.fixture
def ui(browser: Any, live: Live, request: pytest.FixtureRequest) -> Iterator[UI]:
    context = browser.new_context(viewport={"width": 1300, "height": 900}, accept_downloads=True)
    page = context.new_page()
    yield UI(page, live, request.node.name.split("[")[0].removeprefix("test_"))
    context.close()


@pytest.fixture
def scene(live: Live) -> dict[str, Any]:
    from winnow_client import WinnowClient

    with WinnowClient(live.url, ADMIN_KEY) as client:
        ids = upload_scene(client)
    live.drain()
    with live.client() as api:
        flagged = api.get("/episodes", params={"flagged": "true", "sort": "quality"}).json()
    return {"ids": ids, "flagged": flagged["items"]}


def canvas_ink(page: Any, selector: str) -> int:
    """How many pixels of the chart's canvas are not blank: a drawn chart has thousands."""
    return int(
        page.eval_on_selector(
            selector,
            """c => {
                const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                let n = 0;
                for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++;
                return n;
            }""",
        )
    )
