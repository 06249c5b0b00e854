"""Drive the viewer's page in headless Chromium (a test and benchmark instrument).

Debian's ``chromium`` (``/usr/bin/chromium``), driven by Playwright's Python API with
``executable_path`` pointed at it: no browser is downloaded.  WebGL runs on SwiftShader
(software Vulkan behind ANGLE) with ``--use-angle=swiftshader --enable-unsafe-swiftshader``;
``--autoplay-policy=no-user-gesture-required`` lets the page start its audio without a
click, and a fresh profile folder (``--user-data-dir``) keeps every run independent.  Needs the ``test``
extra (``playwright``).
"""

from __future__ import annotations

import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

__all__ = ["CHROMIUM", "FLAGS", "browser_page", "chromium", "chromium_path", "errors",
           "new_page"]

CHROMIUM = "/usr/bin/chromium"
FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-default-apps", "--disable-extensions", "--mute-audio",
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--autoplay-policy=no-user-gesture-required")


def chromium_path() -> str | None:
    """Debian's chromium, or None when it is not installed."""
    return CHROMIUM if Path(CHROMIUM).is_file() else shutil.which("chromium")


@contextmanager
def chromium():
    """A fresh headless Chromium (its own profile folder, removed after); yields the
    Playwright browser context."""
    from playwright.sync_api import sync_playwright

    exe = chromium_path()
    if exe is None:
        raise FileNotFoundError("chromium is not installed (apt-get install chromium; "
                                "'make setup' does)")
    profile = tempfile.mkdtemp(prefix="vss-chromium-")
    try:
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(
                profile, executable_path=exe, headless=True, args=list(FLAGS))
            try:
                yield ctx
            finally:
                ctx.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def new_page(ctx, width: int = 960, height: int = 720):
    """A page of ``ctx``; returns ``(page, messages)``.

    ``messages`` collects ``(type, text)`` of every console message and ``("pageerror",
    text)`` of every uncaught exception, in order.
    """
    page = ctx.new_page()
    page.set_viewport_size({"width": width, "height": height})
    messages: list = []
    page.on("console", lambda m: messages.append((m.type, m.text)))
    page.on("pageerror", lambda e: messages.append(("pageerror", str(e))))
    return page, messages


def errors(messages) -> list:
    """The console errors and uncaught exceptions among ``messages``."""
    return [m for m in messages if m[0] in ("error", "pageerror")]


@contextmanager
def browser_page(width: int = 960, height: int = 720):
    """One page of a fresh headless Chromium; yields ``(page, messages)`` (see
    :func:`new_page`)."""
    with chromium() as ctx:
        page, messages = new_page(ctx, width, height)
        yield page, messages
