"""What the tests that drive Chromium share beyond :mod:`shapespace.testing.browser`: the skip
(or, in CI, the failure) where the browser is not installed, and a page whose uncaught errors
are collected. Imports pytest and Playwright, the ``test`` extra's: for the test suite only (the
benchmarks and scripts use ``browser`` alone)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from playwright.sync_api import sync_playwright

from shapespace.testing.browser import CHROMIUM, launch


def sync_playwright_or_skip():
    """Playwright's ``sync_playwright``, for a test that drives Chromium: where Debian's
    Chromium is not installed the calling test is skipped, or it fails where
    ``SHAPESPACE_REQUIRE_BROWSER`` is set (CI installs the browser: a test must not skip there)."""
    if not os.path.exists(CHROMIUM):
        if os.environ.get("SHAPESPACE_REQUIRE_BROWSER"):
            pytest.fail(f"{CHROMIUM} is missing (apt-get install chromium)")
        pytest.skip(f"{CHROMIUM} is not installed (apt-get install chromium)")
    return sync_playwright


@contextmanager
def chromium_page(width: int, height: int) -> Iterator[tuple[object, list[str]]]:
    """(a page of ``width`` x ``height`` px in a new headless Chromium, the list its uncaught
    errors are appended to, for the caller to check); the browser closes after. Skipped (or
    failed) without Chromium, as ``sync_playwright_or_skip``."""
    with sync_playwright_or_skip()() as p:
        b = launch(p)
        pg = b.new_page(viewport={"width": width, "height": height})
        errors: list[str] = []
        pg.on("pageerror", lambda e: errors.append(str(e)))
        yield pg, errors
        b.close()
