"""The results page in a real browser: Debian's chromium, headless, driven by Selenium
through the system chromedriver (given explicitly: Selenium Manager never downloads one).

Skipped, with the reason, where either is not installed (``make browser-packages``).
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from locbench import store
from locbench.report import render_report
from locbench.report.render import REPORT_PAGE
from locbench.studies.output import study_page_text
from locbench.thumbnails import thumbnail_jpeg

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")

webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed")
if not (CHROMIUM.is_file() and CHROMEDRIVER.is_file()):
    pytest.skip(
        f"no browser: {CHROMIUM} or {CHROMEDRIVER} missing (make browser-packages)",
        allow_module_level=True,
    )

from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402


@pytest.fixture(scope="module")
def driver():
    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1280,1600"):
        options.add_argument(argument)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    browser = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    yield browser
    browser.quit()


def _load(driver, path: Path) -> None:
    driver.get(path.resolve().as_uri())
    driver.get_log("performance")  # (earlier pages' events dropped: read after each load)


def _requests(driver) -> list[str]:
    """URLs the page asked for since the last read of the performance log."""
    urls = []
    for entry in driver.get_log("performance"):
        message = json.loads(entry["message"])["message"]
        if message["method"] == "Network.requestWillBeSent":
            urls.append(message["params"]["request"]["url"])
    return urls


def _errors(driver) -> list[dict]:
    return [e for e in driver.get_log("browser") if e["level"] in ("SEVERE", "ERROR")]


def _same(cell: str, value: str) -> bool:
    try:
        number = float(value)
    except ValueError:
        return cell == value
    return cell == "" if math.isnan(number) else float(cell) == float(f"{number:.6g}")


ROWS_JS = """return Array.from(document.querySelectorAll('#jobs-table tbody tr')).map(
  r => Array.from(r.cells).map(c => c.textContent));"""


def test_the_run_page_in_chromium(driver, rendered_run):
    page = rendered_run.run_dir / REPORT_PAGE
    driver.get("about:blank")
    driver.get_log("performance")
    driver.get_log("browser")
    driver.get(page.resolve().as_uri())
    assert driver.title.startswith("locbench run")
    # loaded with no console error, and it asked for nothing but files of the folder
    assert _errors(driver) == []
    requests = _requests(driver)
    assert requests and all(url.startswith(("file://", "data:")) for url in requests), requests

    # the jobs table shows metrics.csv, cell for cell
    metrics = pd.read_csv(rendered_run.run_dir / "metrics.csv", dtype=str, keep_default_na=False)
    header = [th.text for th in driver.find_elements(By.CSS_SELECTOR, "#jobs-table thead th")]
    assert header == list(metrics.columns)
    rows = driver.execute_script(ROWS_JS)
    assert len(rows) == len(metrics)
    for row, (_, expected) in zip(rows, metrics.iterrows(), strict=True):
        for column, cell in zip(header, row, strict=True):
            assert _same(cell, expected[column]), (column, cell, expected[column])

    # clicking a header sorts by it, then the other way
    column = header.index("median_translation_m")
    th = driver.find_elements(By.CSS_SELECTOR, "#jobs-table thead th")[column]
    th.click()
    keys = [float(r[column]) if r[column] else math.nan for r in driver.execute_script(ROWS_JS)]
    numbers = [k for k in keys if not math.isnan(k)]
    assert numbers == sorted(numbers) and keys[: len(numbers)] == numbers  # NaN last
    assert len(set(numbers)) > 2  # (an order to check)
    th.click()
    keys = [float(r[column]) if r[column] else math.nan for r in driver.execute_script(ROWS_JS)]
    numbers = [k for k in keys if not math.isnan(k)]
    assert numbers == sorted(numbers, reverse=True) and keys[: len(numbers)] == numbers

    # a CDF point opens its frame in the frame browser: a finite one and a failed one
    frames = json.loads(driver.find_element(By.ID, "frames-data").get_attribute("textContent"))
    for failed in (False, True):
        point = _clickable_point(driver, failed)
        job, index = point.get_attribute("data-job"), int(point.get_attribute("data-frame"))
        point.click()
        name, translation = frames[job]["frames"][index][:2]
        assert driver.find_element(By.ID, "fb-name").text == name
        assert driver.find_element(By.ID, "fb-label").text.startswith(frames[job]["label"])
        assert driver.find_element(By.ID, "fb-job").get_attribute("value") == job
        shown = driver.find_element(By.ID, "fb-terr").text
        assert ("failed" in shown) == failed == (translation is None)
        current = driver.find_element(By.CSS_SELECTOR, "#fb-list-body tr.current")
        assert current.get_attribute("data-frame") == str(index)
    assert _errors(driver) == []


def _clickable_point(driver, failed: bool):
    """A CDF point that is the topmost element at its centre (so a click lands on it): in
    the failed band or not."""
    return driver.execute_script(
        """
        const failed = arguments[0];
        for (const pt of document.querySelectorAll('svg .pts circle')) {
          const inBand = pt.classList.contains('failed');
          if (inBand !== failed) continue;
          pt.scrollIntoView({block: 'center'});
          const box = pt.getBoundingClientRect();
          const x = box.left + box.width / 2, y = box.top + box.height / 2;
          if (document.elementFromPoint(x, y) === pt) return pt;
        }
        return null;""",
        failed,
    )


def test_a_study_page_links_every_variant(driver, rendered_run, tmp_path):
    study = tmp_path / "study"
    variants = {"first": "runs/first", "second": "runs/second"}
    for folder in variants.values():
        shutil.copytree(rendered_run.run_dir, study / folder)
    # the second variant has one thumbnail: its first scene's first frame
    second = study / variants["second"]
    scene = rendered_run.scenes[0]
    thumbnail = second / store.thumbnail_path(rendered_run.dataset, scene, 0)
    thumbnail.parent.mkdir(parents=True)
    thumbnail.write_bytes(thumbnail_jpeg(np.full((48, 64, 3), (200, 40, 40), np.uint8)))
    render_report(second)
    table = "| variant | x |\n|:--|:--|\n| first | 1 |\n"
    text = study_page_text("# Study: two variants\n", {"table.md": table}, {}, variants)
    (study / REPORT_PAGE).write_text(text)
    driver.get_log("browser")
    _load(driver, study / REPORT_PAGE)
    assert _errors(driver) == []
    links = driver.find_elements(By.CSS_SELECTOR, "#variant-list a")
    assert [a.text for a in links] == list(variants)
    for link, folder in zip(links, variants.values(), strict=True):
        target = (study / folder / REPORT_PAGE).resolve()
        assert link.get_attribute("href") == target.as_uri() and target.is_file()
    links[1].click()
    assert driver.current_url == (study / "runs/second" / REPORT_PAGE).resolve().as_uri()
    assert driver.title.startswith("locbench run")
    # the frame browser opens on the first job's first frame: its thumbnail, loaded, and
    # no placeholder; the next frame has none: the placeholder alone
    image, placeholder = (driver.find_element(By.ID, i) for i in ("fb-thumb", "fb-nothumb"))
    assert scene in driver.find_element(By.ID, "fb-label").text
    assert image.is_displayed() and not placeholder.is_displayed()
    assert driver.execute_script("return arguments[0].naturalWidth", image) == 120
    driver.find_element(By.ID, "fb-next").click()
    assert placeholder.is_displayed() and not image.is_displayed()
    assert _errors(driver) == []
