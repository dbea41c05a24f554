"""Screenshot of a run's viewer page in headless Chromium (Debian's ``chromium`` + Playwright for Python).

``python -m transfer4d.viewer.screenshot OUT PNG [--frame N] [--width W] [--height H]`` writes the page of OUT
(rebuilt first) as a PNG, e.g. ``docs/viewer.png`` from ``demo-output``. Never downloads a browser.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

from transfer4d.errors import InputError

log = logging.getLogger(__name__)

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = (
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
)


@contextmanager
def chromium_context(*, width: int = 1400, height: int = 800):
    """A Playwright browser context on ``/usr/bin/chromium`` with a fresh profile (``--user-data-dir``)."""
    if not CHROMIUM.exists():
        raise InputError(f"{CHROMIUM}: not installed (apt-get install -y chromium)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise InputError(
            "playwright is not installed (pip install playwright; no browser download needed)"
        ) from None
    with sync_playwright() as p, tempfile.TemporaryDirectory(prefix="t4d-chromium-") as profile:
        context = p.chromium.launch_persistent_context(
            profile,
            executable_path=str(CHROMIUM),
            headless=True,
            args=list(CHROMIUM_ARGS),
            viewport={"width": width, "height": height},
        )
        try:
            yield context
        finally:
            context.close()


def take_screenshot(
    out_dir: str | os.PathLike,
    png: str | os.PathLike,
    *,
    frame: int | None = None,
    width: int = 1400,
    height: int = 800,
    context=None,
) -> Path:
    """Rebuild the page if stale, open it from disk at ``frame`` (default: the middle), save ``png``.

    context : an open Playwright browser context to use (else one is started with ``chromium_context``)
    """
    from transfer4d.viewer.page import viewer_is_stale, write_viewer

    out = Path(out_dir)
    if viewer_is_stale(out):
        write_viewer(out)
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    if context is None:
        with chromium_context(width=width, height=height) as own:
            return _shoot(own, out, png, frame, width, height)
    return _shoot(context, out, png, frame, width, height)


def _shoot(context, out: Path, png: Path, frame: int | None, width: int, height: int) -> Path:
    page = context.new_page()
    try:
        page.set_viewport_size({"width": width, "height": height})
        page.goto((out / "index.html").resolve().as_uri())
        page.wait_for_function("window.T4D_READY === true || window.T4D_ERROR !== undefined", timeout=60_000)
        error = page.evaluate("window.T4D_ERROR || null")
        if error:
            raise InputError(f"{out / 'index.html'}: {error}")
        frames = page.evaluate("window.T4D_info.frames")
        page.evaluate(f"window.T4D_setFrame({frames // 2 if frame is None else int(frame)})")
        page.screenshot(path=str(png))
    finally:
        page.close()
    log.info("wrote %s", png)
    return png


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m transfer4d.viewer.screenshot", description=__doc__.split("\n")[0]
    )
    parser.add_argument("out", type=Path, help="run output folder")
    parser.add_argument("png", type=Path, help="PNG to write")
    parser.add_argument("--frame", type=int, default=None, help="frame to show (default: the middle one)")
    parser.add_argument("--width", type=int, default=1400)
    parser.add_argument("--height", type=int, default=800)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        take_screenshot(args.out, args.png, frame=args.frame, width=args.width, height=args.height)
    except InputError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
