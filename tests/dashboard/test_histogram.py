"""The job page's "Errors after calibration" histogram as chromium lays it out with the
dashboard's own stylesheet, in a page card at 1280 px: its height follows the number of
values (one row per bin, a few values make a small chart) up to a bound, and never the
page's width (six values used to be drawn about 650 px tall)."""

from __future__ import annotations

from typing import Any

import pytest

from app.dashboard import svg

pytestmark = pytest.mark.browser


def _rendered(page: Any, errors_mm: list[float]) -> dict[str, float]:
    """The histogram's box (CSS px) in a card of the login page (base.html, app.css)."""
    page.evaluate(
        "(html) => { document.querySelector('main').innerHTML ="
        " `<div class='grid2'><section class='card' id='h'>${html}</section></div>`; }",
        str(svg.histogram(errors_mm)),
    )
    box = page.locator("#h svg.hist").bounding_box()
    assert box is not None
    return {"width": box["width"], "height": box["height"]}


def test_the_histogram_height_follows_its_values(page: Any) -> None:
    page.goto("/login")
    values = [0.004, 0.006, 0.0065, 0.008, 0.011, 0.012]
    sizes = {n: _rendered(page, values[:n] if n <= 6 else values * (n // 6)) for n in (1, 3, 6, 60)}
    heights = [sizes[n]["height"] for n in (1, 3, 6, 60)]
    assert heights == sorted(heights) and len(set(heights)) == 4, sizes  # grows with the values
    assert sizes[6]["height"] < 200, sizes  # six values: six rows
    # bounded: more values fill the same number of rows
    assert _rendered(page, values * 50)["height"] == sizes[60]["height"]
    assert sizes[60]["height"] <= svg.HIST_MAX_BINS * svg.HIST_ROW_PX + 40
    # the page's width does not stretch it
    page.set_viewport_size({"width": 1900, "height": 900})
    assert _rendered(page, values)["height"] == sizes[6]["height"]
    # rows name their range in mm and their count
    rows = page.locator("#h svg.hist rect.bar")
    assert rows.count() == 6
    assert page.locator("#h svg.hist").get_attribute("aria-label") == (
        "errors after calibration: 6 values, mm"
    )
