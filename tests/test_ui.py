"""The curator UI in a real headless Chromium (Debian's), driven by Playwright; the browser
fixtures are in tests/browser.py."""

from __future__ import annotations

from typing import Any

import httpx
import pytest

from tests.browser import UI, canvas_ink
from tests.conftest import ADMIN_KEY, Live

pytestmark = pytest.mark.parametrize("settings", ["sqlite"], indirect=True)


def test_flagged_queue_episode_chart_review_and_reload(
    ui: UI, live: Live, scene: dict[str, Any]
) -> None:
    curator = live.key("curator")
    ui.sign_in(curator)
    ui.shot("datasets")
    ui.go("#/flagged", "#queue tr[data-id]")
    rows = ui.page.locator("#queue tr[data-id]")
    assert rows.count() == len(scene["flagged"])
    # Worst quality first, as the API orders them; each reason is explained in words.
    assert rows.first.get_attribute("data-id") == scene["flagged"][0]["id"]
    legend = ui.page.locator("#reason-legend").inner_text()
    assert "NaN or infinite" in legend
    ui.shot("flagged")

    nan_episode = next(
        e for e in scene["flagged"] if "nan_or_inf" in {f["reason"] for f in e["flags"]}
    )
    ui.page.click(f"#queue tr[data-id='{nan_episode['id']}'] a")
    ui.page.wait_for_selector("#chart-action canvas")
    ui.page.wait_for_selector("main[data-page=episodes]")
    with live.client() as api:
        series = api.get(f"/episodes/{nan_episode['id']}/series").json()["streams"]["action"]
    chart = ui.page.locator("#chart-action")
    assert chart.get_attribute("data-dims") == str(len(series["values"]))
    assert chart.get_attribute("data-points") == str(len(series["t"]))
    assert chart.get_attribute("data-steps") == str(series["steps"])
    assert float(chart.get_attribute("data-first-value")) == pytest.approx(series["values"][0][0])
    assert chart.get_attribute("data-nonfinite") == str(len(series["nonfinite"])) != "0"
    assert canvas_ink(ui.page, "#chart-action canvas") > 1000
    assert "nan_or_inf" in ui.page.locator("#flags").inner_text()
    ui.shot("episode")

    ui.page.fill("#review-note", "logger dropped samples")
    ui.page.click("#review-drop")
    ui.page.wait_for_selector("#review-history .badge.drop")
    ui.page.reload()
    ui.page.wait_for_selector("#review-history .badge.drop")
    assert ui.page.locator("#verdict").inner_text() == "drop"
    assert "logger dropped samples" in ui.page.locator("#review-history").inner_text()
    ui.shot("episode-reviewed")
    # The verdict is the server's, not the page's.
    with live.client() as api:
        history = api.get(f"/episodes/{nan_episode['id']}/reviews").json()
    assert [r["verdict"] for r in history] == ["drop"]
    ui.check_clean()


def test_queue_is_keyboard_driven(ui: UI, live: Live, scene: dict[str, Any]) -> None:
    ui.sign_in(live.key("curator"))
    ui.go("#/flagged?reviewed=false", "#queue tr[data-id]")
    first, second = (r["id"] for r in scene["flagged"][:2])
    ui.page.keyboard.press("a")  # keep the selected (first) row, move on
    ui.page.wait_for_selector(f"#queue tr[data-id='{first}'] .badge.keep")
    assert ui.page.locator("tr.selected").get_attribute("data-id") == second
    ui.page.keyboard.press("d")
    ui.page.wait_for_selector(f"#queue tr[data-id='{second}'] .badge.drop")
    ui.page.keyboard.press("k")
    ui.page.keyboard.press("k")
    assert ui.page.locator("tr.selected").get_attribute("data-id") == first
    ui.shot("keyboard")
    ui.page.keyboard.press("Enter")
    ui.page.wait_for_selector("main[data-page=episodes]")
    assert first in ui.page.url
    ui.go("#/flagged?reviewed=false", "main[data-page=flagged]")
    left = {r.get_attribute("data-id") for r in ui.page.locator("#queue tr[data-id]").all()}
    assert first not in left and second not in left
    with live.client() as api:
        assert api.get(f"/episodes/{first}").json()["verdict"] == "keep"
        assert api.get(f"/episodes/{second}").json()["verdict"] == "drop"
    ui.check_clean()


def test_dataset_page_histograms_and_spot_check(ui: UI, live: Live, scene: dict[str, Any]) -> None:
    ui.sign_in(ADMIN_KEY)
    ui.go("#/datasets/pick_place", "#hist-length canvas")
    ui.page.wait_for_selector("#hist-jerk canvas")
    with live.client() as api:
        report = api.get("/datasets/pick_place/report").json()
    hist = ui.page.locator("#hist-length")
    assert hist.get_attribute("data-total") == str(report["scored"])
    assert float(hist.get_attribute("data-upper")) == pytest.approx(
        report["histograms"]["length"]["upper"]
    )
    assert canvas_ink(ui.page, "#hist-length canvas") > 500
    checks = ui.page.locator("#checks").inner_text()
    assert "success_rate" in checks and ("pass" in checks or "warn" in checks)
    assert ui.page.locator("#normalization tbody tr").count() == report["actions"]["dims"]
    ui.shot("dataset")

    ui.page.fill("#spot-fraction", "0.1")
    ui.page.fill("#spot-seed", "3")
    ui.page.click("#start-spot-check")
    ui.page.wait_for_selector("main[data-page=spot-checks] #spot-episode")
    ui.shot("spot-check")
    total = round(report["scored"] * 0.1)
    for i in range(total):
        assert f"Reviewed {i} / {total}" in ui.page.locator("#spot-status").inner_text()
        ui.page.keyboard.press("d" if i == 0 else "a")
        ui.page.wait_for_selector(f"#spot-status :text('Reviewed {i + 1} / {total}')")
    ui.page.wait_for_selector("#spot-done")
    status = ui.page.locator("#spot-status").inner_text()
    with live.client() as api:
        check = api.get("/datasets/pick_place/spot-checks").json()[0]
    assert check["reviewed"] == check["total"] == total
    assert f"{100 * check['agreement']:.1f} %" in status
    ui.shot("spot-check-done")
    ui.check_clean()


def test_mixing_page_weights_and_preview(ui: UI, live: Live, scene: dict[str, Any]) -> None:
    ui.sign_in(live.key("trainer"))
    ui.go("#/mixing?strategy=temperature&T=0.5&n=30&seed=1", "#mix-datasets")
    ui.page.wait_for_selector("#weights-chart canvas")
    with live.client() as api:
        table = api.get("/mix/weights", params={"T": "0.5"}).json()
        mix = api.get("/mix", params={"T": "0.5", "n": 30, "seed": 1}).json()
    assert ui.page.locator("#weights-chart").get_attribute("data-datasets") == str(
        len(table["sizes"])
    )
    assert canvas_ink(ui.page, "#weights-chart canvas") > 1000
    assert mix["id"] in ui.page.locator("#mix-preview").inner_text()
    shown = ui.page.locator("#mix-datasets tbody tr").all_inner_texts()
    for name, count in mix["counts"].items():
        assert any(row.startswith(name) and f"\t{count}\t" in row for row in shown), shown
    ui.shot("mixing")
    # A trainer cannot review: the buttons are not offered on an episode either.
    ui.go(f"#/episodes/{scene['ids'][0]}", "main[data-page=episodes]")
    assert ui.page.locator("#review-keep").count() == 0
    assert "cannot review" in ui.page.locator("#flags").inner_text()
    ui.check_clean()


def test_sign_in_refuses_a_bad_key_and_sign_out_forgets(ui: UI, live: Live) -> None:
    ui.page.goto(f"{live.url}/ui/#/flagged")
    ui.page.wait_for_selector("#api-key")  # no key yet: the login page, whatever the route
    ui.page.fill("#api-key", "wn_0123456789abcdef_wrong")
    ui.page.click("#login button[type=submit]")
    ui.page.wait_for_selector("#banner:not([hidden])")
    assert "not valid" in ui.page.locator("#banner").inner_text()
    ui.shot("login-refused")
    ui.page.fill("#api-key", ADMIN_KEY)
    ui.page.click("#login button[type=submit]")
    ui.page.wait_for_selector("main[data-page=flagged]")  # back where the user was going
    ui.page.click("#signout")
    ui.page.wait_for_selector("#api-key")
    assert ui.page.evaluate("sessionStorage.getItem('winnow.key')") is None
    robot = live.key("robot")
    ui.page.fill("#api-key", robot)
    ui.page.click("#login button[type=submit]")
    ui.page.wait_for_selector("#banner:not([hidden])")
    assert "robot key cannot read" in ui.page.locator("#banner").inner_text()
    ui.shot("robot-forbidden")


def test_ui_assets_are_local_and_guarded(live: Live) -> None:
    with httpx.Client(base_url=live.url) as c:
        page = c.get("/ui/")
        assert page.status_code == 200 and "uPlot.iife.min.js" in page.text
        assert "default-src 'self'" in page.headers["content-security-policy"]
        assert "frame-ancestors 'none'" in page.headers["content-security-policy"]
        assert c.get("/ui/vendor/uPlot.iife.min.js").status_code == 200
        assert c.get("/", follow_redirects=False).headers["location"] == "/ui/"
        for bad in ("/ui/../pyproject.toml", "/ui/%2e%2e/service/app.py", "/ui/nope.js"):
            r = c.get(bad)
            assert r.status_code == 404, bad
        # The page is public; the data behind it is not.
        assert c.get("/datasets").status_code == 401


@pytest.mark.parametrize("path", ["/docs", "/redoc"])
def test_api_docs_render_with_no_request_leaving_the_origin(ui: UI, live: Live, path: str) -> None:
    # On a lab network without internet the docs must still render: every asset is served by
    # the service itself.
    ui.page.goto(f"{live.url}{path}")
    if path == "/docs":
        ui.page.wait_for_selector(".opblock-summary-path", state="attached")
        paths = ui.page.locator(".opblock-summary-path").all_inner_texts()
        assert "/mix" in paths and "/episodes" in paths
    else:
        ui.page.wait_for_selector("[data-section-id]", state="attached")
        assert ui.page.locator("[data-section-id^='tag/mixing']").count() > 0
    # The first screen only: a full-page shot of ReDoc's one long page took 7-10 s.
    ui.shot(path.strip("/"), full_page=False)
    assert ui.foreign == [], f"requests left the service's origin: {ui.foreign}"
    ui.check_clean()
