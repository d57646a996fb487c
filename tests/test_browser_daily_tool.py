"""End to end, the daily tool on the steel-beam scan in the real app (issue 16), with one server:

* *Next failed disc* picks a disc without a pose and the Inspect panel says which check it failed,
  and by how much;
* every *Colour discs by* and *Colour cloud by* option (Layers folder) shows its own legend, with
  the counts the status line shows (the blast dose once the optimised plans came);
* *Save settings* (Presets folder) downloads the current τd; after τd is moved, *Load settings*
  with that file brings the slider and the result (its segment count) back.

One server (`sldseg serve` on the bundled scan) in Debian's headless Chromium, as tests/test_browser.py;
the tests share it and its page, in this order. (The first view's framing: tests/test_browser_framing.py.)
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import numpy as np
import pytest

from tests.test_browser import CHROMIUM, CHROMIUM_ARGS, ROOT, serving

SCAN = ROOT / "assets" / "scans" / "steel_beams_tls.txt"

#: The Inspect panel's text for a disc without a pose, once its failed check is known.
PICKED = re.compile(r"SLD (\d+): no pose, status (\w+)\s+failed check: (.+)")
#: A measured value and the bound it broke, with units ("clearance 0.012 m < 0.030 m").
COMPARISON = re.compile(r"-?\d+\.\d+ ?(m|°) [<>] (its limit )?-?\d+\.\d+ ?(m|°)")
#: The check each failure status is explained by.
CHECKS = {"out_of_reach": ("reach", "stand-off", "angle", "aim", "convergence"), "joint_limits": ("joint",),
          "self_collision": ("self-collision",), "environment_collision": ("clearance",),
          "stream_blocked": ("stream blocked",)}

#: The status line once a result shows (not while working): segments, isolated, posed/SLDs, failures.
STATUS = re.compile(r"(\d+) segments, (\d+) isolated, (\d+)/(\d+) SLDs posed(?:; (\d+) without: (.+))?")
#: The legends (as the page's text: bold and line breaks gone to plain text and newlines).
SEGMENT_LEGEND = re.compile(r"(\d+) segments, one colour each(?: \(largest [\d, …]+ SLDs\))?\s*\n"
                            r"⬜ isolated: (\d+)\s*\n⬛ no pose: (\d+)")
STATUS_LEGEND = re.compile(r"Discs by pose status((?:\s*\n\S+ [a-z ]+: [\d,]+)+)")
STATUS_LINE = re.compile(r"\S+ ([a-z ]+): ([\d,]+)")
NEUTRAL_LEGEND = re.compile(r"Neutral grey, lighter higher up")
HEIGHT_LEGEND = re.compile(r"Height 🟦 (-?\d+\.\d\d) m → 🟨 (-?\d+\.\d\d) m")
DOSE_LEGEND = re.compile(r"⬜ not maintained · 🟦 under target (\d+) % · 🟩 on target (\d+) % · "
                         r"🟥 over 2× target (\d+) %\s*\nTarget (\d+) s/m² .*median (\d+\.\d\d)× target; "
                         r"overspray (\d+) %")
#: The cloud's first-pass legend for the dose: the plans that give it are still being optimised.
DOSE_PENDING = "follows with the optimised plans"
TAU_D = "τd centres (m)"


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    from playwright.sync_api import sync_playwright

    out = tmp_path_factory.mktemp("serve_daily_tool")
    started = time.monotonic()
    with serving(out, str(SCAN)) as url:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            context = browser.new_context(viewport={"width": 1400, "height": 900}, accept_downloads=True)
            pg = context.new_page()
            pg.goto(url)
            pg.wait_for_selector("text=/\\d+ segments/", timeout=180_000)
            print(f"\nfirst result after {time.monotonic() - started:.0f} s")
            yield pg, out
            browser.close()
    print(f"\nserver and page for {time.monotonic() - started:.0f} s")


def no_traceback(out: Path) -> None:
    log = (out / "server.log").read_text()
    assert "Traceback" not in log, log


def status(page, timeout: float = 300.0, until=lambda m: True) -> re.Match:
    """The status line's match once it shows a result for which ``until`` holds (not while working)."""
    deadline = time.monotonic() + timeout
    text = ""
    while True:
        line = page.locator("p", has_text=STATUS)
        if line.count():
            text = line.first.inner_text()
            match = STATUS.search(text)
            if match and until(match):
                return match
        else:
            text = page.locator("p", has_text=re.compile("Working|segments")).first.inner_text()
        if time.monotonic() > deadline:
            pytest.fail(f"the status line did not come to the expected result: {text!r}")
        time.sleep(0.2)


def failures(match: re.Match) -> dict[str, int]:
    """The status line's failure counts by name ("environment collision": 27, …)."""
    if not match.group(6):
        return {}
    return {name: int(n.replace(",", "")) for n, name in re.findall(r"([\d,]+) ([a-z ]+?)(?:,|$)", match.group(6))}


def picked(page, after: str | None = None) -> re.Match:
    """The panel's text once a failed check with its numbers shows (and it differs from `after`)."""
    text = ""
    for _ in range(300):
        text = page.locator("p", has_text="failed check:").first.inner_text(timeout=30_000)
        match = PICKED.search(text)
        if match and COMPARISON.search(match.group(3)) or (match and "overlap" in match.group(3)):
            if match.group(0) != after:
                return match
        page.wait_for_timeout(100)
    pytest.fail(f"no failed check shown: {text!r}")


def test_next_failed_disc_shows_the_check_that_failed_and_by_how_much(page):
    page, out = page
    shown = status(page)
    assert shown.group(5), f"the steel beams should have discs without a pose: {shown.group(0)!r}"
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
    no_traceback(out)


# ---- legends ---------------------------------------------------------------------------------------

def dropdown(page, label: str):
    """The Layers folder's dropdown labelled ``label``."""
    return page.locator(f'[id="{page.locator("label", has_text=label).first.get_attribute("for")}"]')


def options(page, label: str) -> list[str]:
    """The options the dropdown offers, as the page lists them."""
    dropdown(page, label).click()
    listed = page.get_by_role("option")
    listed.first.wait_for(timeout=10_000)
    names = [o.inner_text().strip() for o in listed.all()]
    page.keyboard.press("Escape")
    return names


def choose(page, label: str, option: str) -> None:
    box = dropdown(page, label)
    box.click()
    page.get_by_role("option", name=option, exact=True).click()
    deadline = time.monotonic() + 10
    while box.input_value() != option:
        assert time.monotonic() < deadline, f"{label} shows {box.input_value()!r}, not {option!r}"
        time.sleep(0.1)


def legend(page, label: str, pattern: re.Pattern, timeout: float = 60.0, pending: str | None = None) -> re.Match:
    """The legend under the dropdown ``label`` (the markdown that follows it) once it matches pattern;
    while it says ``pending``, wait up to ``timeout`` s."""
    text_of = dropdown(page, label).locator("xpath=following::p[1]")
    deadline = time.monotonic() + timeout
    text = ""
    while time.monotonic() < deadline:
        text = text_of.inner_text()
        match = pattern.search(text)
        if match:
            return match
        time.sleep(0.25)
    pytest.fail(f"{label}: not its legend after {timeout:.0f} s{' (' + pending + ')' if pending else ''}: {text!r}")


def test_each_colouring_shows_its_legend(page):
    page, out = page
    page.get_by_role("checkbox", name="SLD discs", exact=True).scroll_into_view_if_needed()
    shown = status(page)
    n_segments, n_isolated, n_posed, n_slds = (int(shown.group(k)) for k in range(1, 5))
    failed = failures(shown)
    print(f"\nstatus: {shown.group(0)}")
    assert sum(failed.values()) == int(shown.group(5) or 0) == n_slds - n_posed, shown.group(0)

    def segments_legend(label: str, match: re.Match) -> None:
        k, isolated, no_pose = (int(match.group(j)) for j in range(1, 4))
        assert (k, isolated, no_pose) == (n_segments, n_isolated, n_slds - n_posed), \
            f"{label}: legend {match.group(0)!r} against the status line {shown.group(0)!r}"

    def disc_checks(option: str) -> None:
        if option == "segment":
            match = legend(page, "Colour discs by", SEGMENT_LEGEND)
            segments_legend("discs by segment", match)
        elif option == "pose status":
            match = legend(page, "Colour discs by", STATUS_LEGEND)
            counts = {name: int(n.replace(",", "")) for name, n in STATUS_LINE.findall(match.group(1))}
            assert counts.get("ok") == n_posed, f"{counts} against {shown.group(0)!r}"
            assert sum(counts.values()) == n_slds
            assert {name: n for name, n in counts.items() if name != "ok" and n} == failed, \
                f"{counts} against {shown.group(0)!r}"
        else:
            pytest.fail(f"Colour discs by {option!r}: no legend known to check")
        print(f"discs by {option}: {match.group(0)!r}")

    z = np.loadtxt(SCAN, usecols=2)

    def cloud_checks(option: str) -> None:
        if option == "neutral":
            match = legend(page, "Colour cloud by", NEUTRAL_LEGEND)
        elif option == "height":
            match = legend(page, "Colour cloud by", HEIGHT_LEGEND)
            lo, hi = float(match.group(1)), float(match.group(2))
            assert abs(lo - z.min()) <= 0.006 and abs(hi - z.max()) <= 0.006, \
                f"{match.group(0)!r}: the scan's heights are {z.min():.3f} m to {z.max():.3f} m"
        elif option == "segment":
            match = legend(page, "Colour cloud by", re.compile(SEGMENT_LEGEND.pattern
                                                             + r"\s*\nlight grey: points on no disc"))
            segments_legend("cloud by segment", match)
        elif option == "blast dose":
            started = time.monotonic()
            match = legend(page, "Colour cloud by", DOSE_LEGEND, timeout=300.0, pending=DOSE_PENDING)
            under, ok, over = (int(match.group(j)) for j in range(1, 4))
            assert abs(under + ok + over - 100) <= 2, match.group(0)  # shares of the maintained area, rounded
            assert int(match.group(4)) > 0 and float(match.group(5)) > 0
            print(f"(the dose after {time.monotonic() - started:.0f} s)")
        else:
            pytest.fail(f"Colour cloud by {option!r}: no legend known to check")
        print(f"cloud by {option}: {match.group(0)!r}")

    for label, checks, expected in (("Colour discs by", disc_checks, {"segment", "pose status"}),
                                    ("Colour cloud by", cloud_checks, {"neutral", "height", "segment", "blast dose"})):
        offered = options(page, label)
        assert set(offered) >= expected, f"{label} offers {offered}"
        if label == "Colour cloud by":  # the first view: a grey cloud under the coloured discs
            assert offered[0] == "neutral", offered
            checks("neutral")
        for option in (*offered, offered[0]):  # every option, then back to the first
            choose(page, label, option)
            checks(option)
    # The dose came with the optimised plans: the result (and its counts) are the same.
    assert status(page).group(0) == shown.group(0)
    no_traceback(out)


# ---- presets ---------------------------------------------------------------------------------------

def slider(page, label: str):
    return page.locator(f'[id="{page.locator("label", has_text=label).first.get_attribute("for")}"] [role=slider]')


def slider_values(page, label: str) -> tuple[float, float]:
    """The value the slider's thumb is at, and the value the number box beside it shows."""
    box = page.locator(f'[id="{page.locator("label", has_text=label).first.get_attribute("for")}"]').locator(
        "xpath=following::input[contains(@class, 'NumberInput-input')][1]")
    return float(slider(page, label).get_attribute("aria-valuenow")), float(box.input_value())


def slider_shows(page, label: str, value: float, timeout: float = 30.0) -> None:
    """Wait until the slider's thumb and its number box both show ``value``."""
    deadline = time.monotonic() + timeout
    while (shown := slider_values(page, label)) != (pytest.approx(value, abs=1e-9),) * 2:
        assert time.monotonic() < deadline, f"{label}: thumb at {shown[0]}, box shows {shown[1]}, not {value}"
        time.sleep(0.2)


def test_settings_saved_and_loaded_bring_the_slider_and_the_result_back(page, tmp_path):
    page, out = page
    saved_status = status(page)
    saved_segments = int(saved_status.group(1))
    tau_d, box = slider_values(page, TAU_D)
    assert box == tau_d
    page.get_by_text("Presets", exact=True).click()  # the folder opens
    save = page.get_by_role("button", name="Save settings")
    save.wait_for(state="visible", timeout=10_000)
    downloads = []
    page.on("download", downloads.append)
    save.click()
    # Sent without save_immediately, viser offers the file as a link in a notification: click it.
    link = page.locator('.mantine-Notification-root a[download="sldseg-settings.json"]')
    deadline = time.monotonic() + 30
    while not downloads:
        assert time.monotonic() < deadline, "Save settings: no download, no link to one"
        if link.count():
            with page.expect_download(timeout=30_000):
                link.first.click()
        time.sleep(0.1)
    page.remove_listener("download", downloads.append)
    (download,) = downloads
    assert download.suggested_filename == "sldseg-settings.json"
    saved = tmp_path / download.suggested_filename
    download.save_as(saved)
    document = json.loads(saved.read_text())
    print(f"\nsaved τd {document['params']['tau_d']} (slider {tau_d}), result {saved_status.group(0)!r}")
    assert document["params"]["tau_d"] == pytest.approx(tau_d, abs=1e-9)

    # τd to its least: the slider shows it, and the result changes.
    thumb = slider(page, TAU_D)
    lowest = float(thumb.get_attribute("aria-valuemin"))
    assert lowest != tau_d
    deadline = time.monotonic() + 10
    while slider_values(page, TAU_D)[0] != lowest:  # the page re-renders: press until it took
        assert time.monotonic() < deadline, thumb.get_attribute("aria-valuenow")
        thumb.focus()
        thumb.press("Home")
    slider_shows(page, TAU_D, lowest)
    moved = status(page, until=lambda m: int(m.group(1)) != saved_segments)
    print(f"τd moved to {slider_values(page, TAU_D)} (thumb, box): {moved.group(0)!r}")

    # Load settings with the saved file: τd and the result come back.
    load = page.get_by_role("button", name="Load settings")
    with page.expect_file_chooser(timeout=10_000) as chooser:
        load.click()
    chooser.value.set_files(str(saved))
    slider_shows(page, TAU_D, tau_d)
    back = status(page, until=lambda m: int(m.group(1)) != int(moved.group(1)), timeout=180.0)
    print(f"loaded: τd {slider_values(page, TAU_D)} (thumb, box), {back.group(0)!r}")
    assert back.group(0) == saved_status.group(0), \
        f"{back.group(0)!r} after loading, saved with {saved_status.group(0)!r}"
    assert page.locator(".mantine-Notification-root", has_text="Settings not loaded").count() == 0
    no_traceback(out)
