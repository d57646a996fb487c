"""Screenshots of the app for the README's walk-through, taken in headless Chromium (Debian's).

Starts ``sldseg serve`` on the real steel-beam scan, waits for the result and saves, in
docs/figures/: the first, framed view (walkthrough_framed.png); the discs coloured by pose
status with a failed disc's check in Inspect (walkthrough_why_no_pose.png); and the Compare
table after pinning the metrics and moving τd from 0.2 to 0.1 m (walkthrough_compare.png).

    .venv/bin/python scripts/app_walkthrough.py [--out docs/figures]
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--no-first-run", "--use-gl=swiftshader",
                 "--enable-unsafe-swiftshader"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(out: Path) -> tuple[subprocess.Popen, str]:
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "sldseg", "serve", "assets/scans/steel_beams_tls.txt",
                             "--port", str(port), "--out-dir", str(out)], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while True:
        try:
            urllib.request.urlopen(url, timeout=1)
            return proc, url
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise SystemExit("the server did not start") from None
            time.sleep(0.5)


def pick(page, label: str, option: str) -> None:
    """Choose ``option`` in the dropdown labelled ``label``."""
    box = page.locator("label", has_text=label).first.get_attribute("for")
    page.locator(f'[id="{box}"]').click()
    page.get_by_role("option", name=option, exact=True).click()


def settle(page, seconds: float = 3.0) -> None:
    """Let the status line show a finished result and the software renderer draw it."""
    page.wait_for_selector("text=/\\d+ segments/", timeout=180_000)
    time.sleep(seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        proc, url = start_server(Path(tmp))
        try:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_context(viewport={"width": 1400, "height": 900}).new_page()
            page.goto(url)
            settle(page, 8.0)  # the plans with the routing solver follow the first answer
            for close in page.locator(".mantine-Notification-closeButton").all():
                close.click()  # the software-WebGL notice
            page.screenshot(path=args.out / "walkthrough_framed.png")

            pick(page, "Colour discs by", "pose status")
            page.get_by_role("button", name="Next failed disc").click()
            page.locator("text=/failed check/").first.wait_for(timeout=60_000)
            page.locator("text=/failed check/").first.scroll_into_view_if_needed()
            time.sleep(2.0)
            page.screenshot(path=args.out / "walkthrough_why_no_pose.png")
            pick(page, "Colour discs by", "segment")

            page.get_by_text("Compare", exact=True).first.click()
            page.get_by_role("button", name="Pin these metrics").click()
            thumb = page.locator(f'[id="{page.locator("label", has_text="τd centres (m)").get_attribute("for")}"] '
                                 "[role=slider]")
            thumb.focus()
            for _ in range(20):  # τd 0.20 → 0.10 m in steps of 5 mm
                thumb.press("ArrowLeft")
            time.sleep(1.0)
            settle(page, 10.0)
            page.get_by_role("button", name="Frame", exact=True).click()  # the arrow keys also turned the camera
            page.locator("text=/pinned/").first.scroll_into_view_if_needed()
            time.sleep(1.0)
            page.screenshot(path=args.out / "walkthrough_compare.png")
            browser.close()
        finally:
            proc.terminate()
            proc.wait(10)
    print(f"wrote walkthrough_framed.png, walkthrough_why_no_pose.png and walkthrough_compare.png in {args.out}")


if __name__ == "__main__":
    main()
