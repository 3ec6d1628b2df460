"""The episode page's camera filmstrips in Chromium: the frame shown for a time on the action
chart is the frame the API returns for that time, and flagged camera ranges are marked."""

from __future__ import annotations

import io

import numpy as np
import pytest

from tests.browser import UI
from tests.cameras import ros2_camera_episode, textured
from tests.conftest import Live
from tests.factory import OCTET

pytestmark = pytest.mark.parametrize("settings", ["sqlite"], indirect=True)


def test_the_frame_under_the_cursor_is_the_frame_the_api_returns(ui: UI, live: Live) -> None:
    rng = np.random.default_rng(9)
    actions = np.cumsum(rng.normal(0, 0.05, (300, 7)), axis=0)
    black = np.zeros((48, 64, 3), np.uint8)
    data, _ = ros2_camera_episode(
        actions, actions, frame=lambda i: black if 200 <= i < 280 else textured(i),
        metadata={"dataset": "cams", "task": "stack the cups"},
    )  # fmt: skip
    with live.client() as api:
        eid = api.post("/episodes", content=data, headers=OCTET).json()["id"]
    live.drain()
    ui.sign_in(live.key("curator"))
    ui.go(f"#/episodes/{eid}", "#frame-0[data-frame-time]")
    ui.page.wait_for_selector("#strip-0 img.thumb.flagged")  # the black stretch, marked
    assert ui.page.locator("#strip-0 img.thumb").count() == 8
    assert "camera_dark" in ui.page.locator(".filmstrip").inner_text()
    # Hover the action chart three fifths of the way along: the frame follows the cursor.
    over = ui.page.locator("#chart-action .u-over")
    over.scroll_into_view_if_needed()
    box = over.bounding_box()
    assert box is not None
    over.hover(position={"x": box["width"] * 0.6, "y": box["height"] / 2})
    ui.page.wait_for_function(
        "() => Number(document.querySelector('#frame-0').dataset.requested) > 2"
    )
    requested = float(ui.page.get_attribute("#frame-0", "data-requested") or "nan")
    shown = float(ui.page.get_attribute("#frame-0", "data-frame-time") or "nan")
    topic = ui.page.get_attribute("#frame-0", "data-topic")
    with live.client() as api:
        r = api.get(
            f"/episodes/{eid}/frames", params={"topic": topic, "t": requested, "width": 480}
        )
    assert float(r.headers["Winnow-Frame-Time"]) == pytest.approx(shown)
    assert int(ui.page.get_attribute("#frame-0", "data-bytes") or 0) == len(r.content)
    # And the pixels on screen are that JPEG's (decoders may differ by a level or two).
    ui.page.wait_for_function("() => document.querySelector('#frame-0').complete")
    pixels = ui.page.evaluate(
        """() => { const im = document.querySelector('#frame-0');
                   const c = document.createElement('canvas');
                   c.width = im.naturalWidth; c.height = im.naturalHeight;
                   const g = c.getContext('2d'); g.drawImage(im, 0, 0);
                   const px = g.getImageData(0, 0, c.width, c.height).data;
                   return [c.width, c.height, Array.from(px)]; }"""
    )
    from PIL import Image

    with Image.open(io.BytesIO(r.content)) as im:
        want = np.asarray(im.convert("RGBA"), dtype=np.int16)
    got = np.asarray(pixels[2], dtype=np.int16).reshape(pixels[1], pixels[0], 4)
    assert got.shape == want.shape and np.abs(got - want).mean() < 2
    # Clicking the flagged range jumps to its first frame: black.
    ui.page.click(".filmstrip button.link")
    ui.page.wait_for_function(
        "() => Number(document.querySelector('#frame-0').dataset.requested) >= 3.9"
    )
    ui.shot("filmstrip")
    # The flagged queue shows one frame per episode: the start of its flagged camera range.
    ui.go("#/flagged", f"#queue tr[data-id='{eid}'] img.queue-thumb[data-frame-time]")
    at = float(
        ui.page.get_attribute(f"#queue tr[data-id='{eid}'] img.queue-thumb", "data-frame-time")
        or "nan"
    )
    assert 3.9 <= at <= 4.3
    ui.shot("queue")
    ui.check_clean()
