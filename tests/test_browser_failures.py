"""End to end: in the real app on the steel-beam scan, *Next failed disc* picks a disc without a pose
and the Inspect panel says which check it failed, and by how much.

One server (`sldseg serve` on the bundled scan) in Debian's headless Chromium, as tests/test_browser.py.
"""

from __future__ import annotations

import re

import pytest

from tests.test_browser import CHROMIUM, CHROMIUM_ARGS, ROOT, serving

#: The Inspect panel's text for a disc without a pose, once its failed check is known.
PICKED = re.compile(r"SLD (\d+): no pose, status (\w+)\s+failed check: (.+)")
#: A measured value and the bound it broke, with units ("clearance 0.012 m < 0.030 m").
COMPARISON = re.compile(r"-?\d+\.\d+ ?(m|°) [<>] (its limit )?-?\d+\.\d+ ?(m|°)")
#: The check each failure status is explained by.
CHECKS = {"out_of_reach": ("reach", "stand-off", "angle", "aim", "convergence"), "joint_limits": ("joint",),
          "self_collision": ("self-collision",), "environment_collision": ("clearance",),
          "stream_blocked": ("stream blocked",)}


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    from playwright.sync_api import sync_playwright

    out = tmp_path_factory.mktemp("serve_failures")
    with serving(out, str(ROOT / "assets" / "scans" / "steel_beams_tls.txt")) as url:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            pg = browser.new_page(viewport={"width": 1400, "height": 900})
            pg.goto(url)
            yield pg, out
            browser.close()


def picked(page, after: str | None = None) -> re.Match:
    """The panel's text once a failed check with its numbers shows (and it differs from `after`)."""
    text = ""
    for _ in range(300):
        text = page.locator("p", has_text="failed check:").first.inner_text(timeout=30_000)
        match = PICKED.search(text)
        if match and COMPARISON.search(match.group(3)) or (match and "overlap" in match.group(3)):
            if text != after:
                return match
        page.wait_for_timeout(100)
    pytest.fail(f"no failed check shown: {text!r}")


def test_next_failed_disc_shows_the_check_that_failed_and_by_how_much(page):
    page, out = page
    page.wait_for_selector("text=/\\d+ segments/", timeout=180_000)
    status = page.locator("p", has_text=re.compile(r"\d+ segments")).first.inner_text()
    assert "without" in status, f"the steel beams should have discs without a pose: {status!r}"
    button = page.get_by_role("button", name="Next failed disc")
    button.click()
    first = picked(page)
    sld, name, check = int(first.group(1)), first.group(2), first.group(3)
    print(f"\nSLD {sld} ({name}): {check}")
    assert name in CHECKS and check.startswith(CHECKS[name]), first.group(0)
    assert "joints (°): –" in page.locator("p", has_text="failed check:").first.inner_text()  # no pose to show

    # The next one comes later in id order (or wraps round to the first).
    button.click()
    second = picked(page, after=first.group(0))
    assert second.group(2) in CHECKS and second.group(3).startswith(CHECKS[second.group(2)])
    assert int(second.group(1)) != sld
    log = (out / "server.log").read_text()
    assert "Traceback" not in log, log
