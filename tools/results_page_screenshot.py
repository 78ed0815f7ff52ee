"""The README's screenshot of a results page, taken in headless Chromium.

``python tools/results_page_screenshot.py`` (from the repository root) opens
``reports/compare/index.html`` in Debian's Chromium through Selenium and its
chromedriver (``make browser-packages``) and writes ``docs/images/results-page.png``:
the first 1280x1500 pixels of the page, the paper table, the jobs, the error CDFs and
the frame browser's first frame. Repository tooling: not part of the installed package.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--page", type=Path, default=ROOT / "reports/compare/index.html")
    parser.add_argument("--out", type=Path, default=ROOT / "docs/images/results-page.png")
    parser.add_argument("--size", default="1280,1500", help="window WIDTH,HEIGHT in pixels")
    args = parser.parse_args(argv)

    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = "/usr/bin/chromium"
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--hide-scrollbars"):
        options.add_argument(flag)
    options.add_argument(f"--window-size={args.size}")
    driver = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=options)
    try:
        driver.get(args.page.resolve().as_uri())
        time.sleep(1.0)  # the thumbnails and plots load after the document
        driver.save_screenshot(str(args.out))
    finally:
        driver.quit()


if __name__ == "__main__":
    main()
