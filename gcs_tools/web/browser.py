"""Headless Chromium for gcs-web: the end-to-end tests' browser and the main job's screenshot.

The browser is the system's (Debian's ``chromium`` package, ``/usr/bin/chromium``; setup installs
it), driven by Playwright (Python) through its path: nothing ever downloads a browser build.
Each launch gets a fresh user-data directory (removed afterwards) and the flags below (headless,
no sandbox for root and containers, software WebGL, no network but what the page asks for).

::

    python -m gcs_tools.web.browser URL OUT.png [--wait-js EXPR] [--timeout-s S] [--hold]

writes a screenshot of the page once ``EXPR`` (JavaScript, e.g. on ``window.gcs``) is true and
exits 0; 3 when the browser cannot run here (the reason on stderr), 1 when the page never got
there. ``--hold`` keeps the page open (live) after the screenshot until SIGTERM or SIGINT: a
viewer watching the whole flight, as the main job measures its loop figures with.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator

CHROMIUM_PATH = os.environ.get("GCS_WEB_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS: tuple[str, ...] = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
)


def unavailable() -> str | None:
    """Why the browser cannot run here (None: it can)."""
    if not Path(CHROMIUM_PATH).is_file():
        return (f"no browser at {CHROMIUM_PATH}: install Debian's 'chromium' package "
                "(scripts/setup.sh does when run as root)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "Python Playwright is not installed (pip install playwright; the project's test extra has it)"
    return None


@contextlib.contextmanager
def chromium_page(viewport: tuple[int, int] = (1400, 900)) -> Iterator[Any]:
    """A Playwright page in a fresh headless Chromium; ``page.console_problems`` collects every
    console error and uncaught page error (as text) from the start."""
    from playwright.sync_api import sync_playwright

    user_dir = tempfile.mkdtemp(prefix="gcs-web-chromium-")
    try:
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(
                user_dir, executable_path=CHROMIUM_PATH, headless=True, args=list(CHROMIUM_ARGS),
                viewport={"width": viewport[0], "height": viewport[1]})
            try:
                page = ctx.pages[0] if ctx.pages else ctx.new_page()
                problems: list[str] = []
                page.on("console", lambda m: problems.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
                page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
                page.console_problems = problems
                yield page
            finally:
                ctx.close()
    finally:
        shutil.rmtree(user_dir, ignore_errors=True)


def screenshot(url: str, out: str | Path, wait_js: str | None = None, timeout_s: float = 60.0,
               hold: Callable[[], bool] | None = None) -> list[str]:
    """Load ``url``, wait until ``wait_js`` is true (JavaScript expression; at most ``timeout_s``),
    then write a PNG screenshot to ``out``; with ``hold``, keep the page open while ``hold()`` is
    true (checked every 0.5 s). Returns the page's console problems."""
    with chromium_page() as page:
        page.goto(url, timeout=timeout_s * 1000)
        page.wait_for_function("window.gcs && window.gcs.ready", timeout=timeout_s * 1000)
        if wait_js:
            page.wait_for_function(wait_js, timeout=timeout_s * 1000, polling=200)
        page.wait_for_function("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => r(true))))")
        page.screenshot(path=str(out), full_page=True)
        print(f"gcs-web screenshot: {out}", flush=True)
        while hold is not None and hold():
            page.wait_for_timeout(500)
        return list(page.console_problems)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gcs_tools.web.browser", description="Screenshot of a gcs-web page.")
    ap.add_argument("url")
    ap.add_argument("out", type=Path)
    ap.add_argument("--wait-js", default=None, help="JavaScript expression to wait for before the screenshot")
    ap.add_argument("--timeout-s", type=float, default=60.0)
    ap.add_argument("--hold", action="store_true", help="keep the page open after the screenshot until SIGTERM")
    a = ap.parse_args(argv)
    why = unavailable()
    if why:
        print(f"gcs-web screenshot: skipped: {why}", file=sys.stderr)
        return 3
    stopped = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stopped.append(True))
    try:
        problems = screenshot(a.url, a.out, a.wait_js, a.timeout_s, hold=(lambda: not stopped) if a.hold else None)
    except Exception as e:  # noqa: BLE001 - Playwright's TimeoutError and browser failures alike
        print(f"gcs-web screenshot: failed: {type(e).__name__}: {str(e).splitlines()[0]}", file=sys.stderr)
        return 1
    for p in problems:
        print(f"gcs-web screenshot: {p}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
