"""The viewer in a real browser: Debian's headless Chromium driven by Playwright (no browser download).

Loads the page of a small fixture run, served by ``t4d view``'s server and straight from ``file://``, waits
for the scene (``window.T4D_READY``), and checks: no console errors, the canvas is not blank, and moving the
timeline (``window.T4D_setFrame``) changes what the target and source views show.
Set ``T4D_VIEWER_SCREENSHOT=PATH`` to also save a screenshot of the page there (docs/viewer.png).
"""

from __future__ import annotations

import io
import os
import time

import numpy as np
import pytest

from test_viewer_export import grow_fixture_track, write_fixture_run
from transfer4d.viewer import page as viewer_page
from transfer4d.viewer.screenshot import CHROMIUM, chromium_context

BACKGROUND = np.array([0x1B, 0x1C, 0x21])  # the views' clear colour (main.js BACKGROUND)
FRAMES = 8


def _skip_reason() -> str | None:
    if not CHROMIUM.exists():
        return f"{CHROMIUM} not installed (apt-get install -y chromium)"
    if not (viewer_page.node_modules() / "three" / "package.json").is_file():
        return "node_modules/three not installed (npm ci)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright (Python) not installed"
    return None


pytestmark = pytest.mark.skipif(_skip_reason() is not None, reason=_skip_reason() or "")


@pytest.fixture(scope="module")
def browser():
    """Debian's /usr/bin/chromium, headless, fresh profile, with the flags of
    transfer4d.viewer.screenshot.CHROMIUM_ARGS: --no-sandbox --disable-gpu --disable-background-networking
    --disable-component-update --disable-sync --no-first-run --disable-quic."""
    with chromium_context(width=1400, height=800) as context:
        yield context


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    viewer_page.ensure_bundle()  # builds t4d-viewer.bundle.js from node_modules if it is stale
    root = tmp_path_factory.mktemp("viewer-browser")
    full = write_fixture_run(root / "full", frames=FRAMES)
    partial = write_fixture_run(
        root / "partial", frames=FRAMES, capture=False, skeleton=False, glb=False, metrics=False
    )
    grown = write_fixture_run(root / "grown", frames=FRAMES, skeleton=False, glb=False)
    grow_fixture_track(grown, FRAMES // 2)
    for out in (full, partial, grown):
        viewer_page.write_viewer(out)
    return {"full": full, "partial": partial, "grown": grown}


def _open(browser, url: str):
    """Open ``url``; returns the page, the list collecting console errors, and the load time in seconds."""
    page = browser.new_page()
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(f"pageerror: {e}"))
    start = time.perf_counter()
    page.goto(url)
    page.wait_for_function("window.T4D_READY === true || window.T4D_ERROR !== undefined", timeout=30_000)
    assert page.evaluate("window.T4D_ERROR === undefined"), page.evaluate("window.T4D_ERROR")
    return page, errors, time.perf_counter() - start


def _pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)


def _content_fraction(img: np.ndarray) -> float:
    """Fraction of pixels that differ from the background colour."""
    return float((np.abs(img - BACKGROUND).max(axis=-1) > 12).mean())


def _frame_shot(page, frame: int, selector: str) -> np.ndarray:
    page.evaluate(f"window.T4D_setFrame({frame})")
    return _pixels(page.locator(selector).screenshot())


def _check_animates(page) -> None:
    for selector in ("#view-target .stage", "#view-capture .stage", "#view-skeleton .stage"):
        first = _frame_shot(page, 0, selector)
        last = _frame_shot(page, FRAMES - 1, selector)
        assert _content_fraction(first) > 0.01, f"{selector}: blank at frame 0"
        changed = float((np.abs(first - last).max(axis=-1) > 24).mean())
        assert changed > 0.005, f"{selector}: frames 0 and {FRAMES - 1} look the same ({changed:.4f} changed)"
        again = _frame_shot(page, 0, selector)
        assert (
            float((np.abs(first - again).max(axis=-1) > 24).mean()) < changed / 4
        )  # deterministic per frame


def test_served_viewer_renders_and_animates(browser, runs):
    from transfer4d.viewer.server import start_server

    server, url = start_server(runs["full"], port=0)
    try:
        page, errors, seconds = _open(browser, url)
        info = page.evaluate("window.T4D_info")
        assert info["frames"] == FRAMES and info["targetFrames"] == FRAMES
        assert (
            info["has"] == {"points": True, "mesh": True, "skeleton": True, "glb": True}
            and info["missing"] == []
        )
        canvas = _pixels(page.locator("#gl").screenshot())
        assert _content_fraction(canvas) > 0.05, "canvas is blank"
        _check_animates(page)
        assert page.locator(".plot").count() == 2  # per-frame IoU and tracking error
        page.evaluate("window.T4D_setFrame(0)")
        page.click("#play")
        page.wait_for_function("document.getElementById('scrub').value !== '0'", timeout=5_000)
        page.click("#play")
        page.evaluate("window.T4D_setFrame(2)")
        page.keyboard.press("ArrowRight")
        assert page.locator("#frame-label").inner_text() == f"frame 3 / {FRAMES - 1}"
        if os.environ.get("T4D_VIEWER_SCREENSHOT"):
            page.evaluate(f"window.T4D_setFrame({FRAMES // 2})")
            page.screenshot(path=os.environ["T4D_VIEWER_SCREENSHOT"])
        assert errors == []
        assert seconds < 20
        page.close()
    finally:
        server.shutdown()
        server.server_close()


def test_viewer_opens_from_disk(browser, runs):
    page, errors, _ = _open(browser, (runs["full"] / "index.html").resolve().as_uri())
    assert page.evaluate("window.T4D_info.has.glb && window.T4D_info.has.points")
    assert _content_fraction(_pixels(page.locator("#gl").screenshot())) > 0.05
    first = _frame_shot(page, 0, "#view-target .stage")
    last = _frame_shot(page, FRAMES - 1, "#view-target .stage")
    assert float((np.abs(first - last).max(axis=-1) > 24).mean()) > 0.005
    assert errors == []
    page.close()


def test_partial_run_shows_what_exists_and_says_what_is_missing(browser, runs):
    page, errors, _ = _open(browser, (runs["partial"] / "index.html").resolve().as_uri())
    missing = page.locator("#missing")
    assert missing.is_visible()
    text = missing.inner_text()
    for word in ("result.glb", "skeleton.npz", "capture"):
        assert word in text
    assert "No result.glb" in page.locator("#note-target").inner_text()
    shot = _frame_shot(page, 0, "#view-capture .stage")
    assert _content_fraction(shot) > 0.01  # the tracked mesh is there
    assert errors == []
    page.close()


def test_take_screenshot_writes_the_page_png(browser, runs, tmp_path):
    from PIL import Image

    from transfer4d.viewer.screenshot import take_screenshot

    png = take_screenshot(
        runs["full"], tmp_path / "shot.png", frame=3, width=900, height=600, context=browser
    )
    image = np.asarray(Image.open(png).convert("RGB"), dtype=np.int16)
    assert image.shape == (600, 900, 3) and _content_fraction(image) > 0.05


def test_grown_model_is_drawn_as_it_was_at_each_frame(browser, runs):
    page, errors, _ = _open(browser, (runs["grown"] / "index.html").resolve().as_uri())
    before = page.evaluate("window.T4D_setFrame(0), window.T4D_meshFaces()")
    shot_before = _pixels(page.locator("#view-capture .stage").screenshot())
    after = page.evaluate(f"window.T4D_setFrame({FRAMES - 1}), window.T4D_meshFaces()")
    shot_after = _pixels(page.locator("#view-capture .stage").screenshot())
    assert 0 < before < after, (before, after)
    assert "added by fusion" in page.locator("#info-capture").inner_text()

    def orange(img):  # the added surface's tint: red well above blue
        return float(((img[..., 0] - img[..., 2]) > 40).mean())

    assert orange(shot_after) > orange(shot_before) + 0.002, (orange(shot_before), orange(shot_after))
    assert errors == []
    page.close()
