"""The explorer in headless Chromium against a real ``ipalm serve``, offline.

The store is seeded with the reference data and sample uploads (``tests/explorer_data.py``)
before the server starts. Each page is loaded, its visible content checked (names, plots drawn
as SVG by the vendored Vega, table rows), the main links followed, and a screenshot written to
``test-output/explorer/`` (git-ignored) for people to look at. No request may leave 127.0.0.1.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest

from ipalm.graph.registry import open_store
from ipalm.server.launch import serve
from tests.explorer_data import Browsed, populate, seed_leaderboards
from tests.server.test_playground import CHROMIUM, FLAGS

SCREENSHOTS = Path(__file__).resolve().parents[2] / "test-output" / "explorer"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(CHROMIUM is None, reason="no chromium (apt-get install chromium)"),
]  # headless Chromium


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Browsed]]:
    """A served store with the reference data, uploads and the benchmark's tasks and entries."""
    tmp = tmp_path_factory.mktemp("explorer")
    url = f"sqlite:///{tmp}/ipalm.db"
    store = open_store(url, str(tmp / "files"))
    store.setup()
    browsed = populate(store, uploads=40)
    seed_leaderboards(store)  # `ipalm serve` does not seed the benchmark: `ipalm bench seed` does
    store.close()
    with serve(url, tmp / "files") as base:
        yield base, browsed


@pytest.fixture(scope="module")
def browser(site: tuple[str, Browsed], tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            tempfile.mkdtemp(dir=tmp_path_factory.mktemp("chromium")),
            executable_path=CHROMIUM,
            args=FLAGS,
            viewport={"width": 1366, "height": 900},
        )
        try:
            yield context
        finally:
            context.close()


class Visit:
    """One page in the browser, recording every host it talks to and every script error."""

    def __init__(self, context: Any, base: str) -> None:
        self.page = context.new_page()
        self.base = base
        self.hosts: set[str] = set()
        self.errors: list[str] = []
        self.page.on("request", lambda r: self.hosts.add(urlsplit(r.url).netloc))
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.on("console", self.note_policy_violation)

    def note_policy_violation(self, message: Any) -> None:
        """Record a Content-Security-Policy refusal the browser reports on the console."""
        if message.type == "error" and "Content Security Policy" in message.text:
            self.errors.append(message.text)

    def go(self, path: str, shot: str) -> Any:
        response = self.page.goto(self.base + path)
        self.page.wait_for_load_state("networkidle")
        self.shot(shot)
        return response

    def shot(self, name: str) -> None:
        SCREENSHOTS.mkdir(parents=True, exist_ok=True)
        self.page.screenshot(path=str(SCREENSHOTS / f"{name}.png"), full_page=True)

    def plots_drawn(self, at_least: int) -> int:
        self.page.wait_for_selector('div.vega[data-rendered="true"] svg', timeout=20_000)
        self.page.wait_for_function(
            "n => document.querySelectorAll('div.vega[data-rendered=\"true\"] svg').length >= n",
            arg=at_least,
            timeout=20_000,
        )
        failed = self.page.locator("div.vega[data-error]").count()
        assert failed == 0, self.page.locator("div.vega[data-error]").first.get_attribute(
            "data-error"
        )
        drawn: int = self.page.locator('div.vega[data-rendered="true"] svg').count()
        return drawn

    def close(self) -> None:
        assert self.hosts == {urlsplit(self.base).netloc}, self.hosts
        assert self.errors == [], self.errors
        self.page.close()


def test_home_objects_and_an_object_page(browser: Any, site: tuple[str, Browsed]) -> None:
    from playwright.sync_api import expect

    base, _ = site
    v = Visit(browser, base)
    page = v.page
    v.go("/", "home")
    expect(page.locator("h1")).to_have_text("ipalm explorer")
    expect(page.locator(".counts li")).to_have_count(5)
    expect(page.locator("table.measurements tbody tr")).to_have_count(10)
    # Keyboard: the first Tab reaches the skip link, which moves focus to the content.
    page.keyboard.press("Tab")
    expect(page.locator("a.skip")).to_be_focused()
    page.keyboard.press("Enter")
    expect(page.locator("main")).to_be_focused()

    page.get_by_role("link", name="Objects", exact=True).first.click()
    page.wait_for_load_state("networkidle")
    expect(page.locator("table.objects tbody tr")).to_have_count(50)
    v.shot("objects")
    page.get_by_label("Search").fill("banana")
    page.get_by_role("button", name="Filter").click()
    page.wait_for_load_state("networkidle")
    expect(page.locator("#result-count")).to_contain_text("matching “banana”")
    v.shot("objects-search")
    page.locator("table.objects").get_by_role("link", name="banana").first.click()
    page.wait_for_load_state("networkidle")
    expect(page.locator("h1")).to_have_text("banana")
    assert v.plots_drawn(3) >= 3
    expect(page.locator("table.grasps tbody tr")).to_have_count(3)
    expect(page.get_by_text("success")).to_be_visible()
    v.shot("object-banana")
    page.get_by_role("link", name="object 0").click()  # the same-object link
    page.wait_for_load_state("networkidle")
    expect(page.locator("h1")).to_have_text("object 0")
    expect(page.locator("table.measurements tbody tr")).to_have_count(5)
    expect(page.locator(".images img").first).to_be_visible()
    v.shot("object-sample")
    v.close()


def test_category_and_measurement_pages_draw_their_plots(
    browser: Any, site: tuple[str, Browsed]
) -> None:
    from playwright.sync_api import expect

    base, browsed = site
    v = Visit(browser, base)
    page = v.page
    v.go("/categories", "categories")
    page.get_by_role("link", name="fruit", exact=True).first.click()
    page.wait_for_load_state("networkidle")
    expect(page.locator("h1")).to_have_text("fruit")
    drawn = v.plots_drawn(4)
    assert drawn >= 4  # mass, density, volume, sizes ... and the material bars
    # Instance values are drawn as points (Vega's SVG marks carry their mark type as a class).
    assert page.locator("g.mark-symbol path").count() > 0
    assert page.locator("#prior-material svg").count() == 1
    v.shot("category-fruit")

    v.go(f"/measurements/{browsed.series_measurement}", "measurement-series")
    expect(page.locator("h1")).to_contain_text("Measurement of")
    assert v.plots_drawn(2) == 2
    expect(page.get_by_text("gripper pose")).to_be_visible()
    v.go(f"/measurements/{browsed.image_measurement}", "measurement-image")
    image = page.locator("figure.file img")
    expect(image).to_be_visible()
    assert page.evaluate("el => el.naturalWidth", image.element_handle()) == 8
    v.go(f"/measurements/{browsed.audio_measurement}", "measurement-audio")
    expect(page.locator("figure.file audio")).to_have_count(1)
    page.get_by_role("link", name="object 1").first.click()
    page.wait_for_load_state("networkidle")
    expect(page.locator("h1")).to_have_text("object 1")
    v.close()


def test_docs_benchmark_and_not_found(browser: Any, site: tuple[str, Browsed]) -> None:
    from playwright.sync_api import expect

    base, _ = site
    v = Visit(browser, base)
    page = v.page
    v.go("/docs", "docs")
    page.get_by_role("link", name="The GraphQL API").click()
    page.wait_for_load_state("networkidle")
    expect(page.locator("article.doc h1")).to_have_text("The GraphQL API")
    v.shot("doc-api")
    response = v.go("/objects/no-such-object", "not-found")
    assert response.status == 404
    expect(page.locator("h1")).to_have_text("Not found")
    page.get_by_role("link", name="Back to all objects").click()
    page.wait_for_load_state("networkidle")
    expect(page.locator("h1")).to_have_text("Objects")
    v.close()


def test_the_benchmark_and_a_leaderboard(browser: Any, site: tuple[str, Browsed]) -> None:
    from playwright.sync_api import expect

    base, _ = site
    v = Visit(browser, base)
    page = v.page
    v.go("/benchmark", "benchmark")
    expect(page.locator("table.tasks tbody tr")).to_have_count(4)
    page.get_by_role("link", name="ycb-mass", exact=True).click()
    page.wait_for_load_state("networkidle")
    expect(page.locator("h1")).to_have_text("ycb-mass")
    rows = page.locator("table.leaderboard tbody tr")
    expect(rows).to_have_count(4)
    expect(rows.first.locator("td").nth(2)).to_have_text("close-sharp")
    expect(page.locator("table.leaderboard tr.baseline .tag")).to_have_text("baseline")
    # The ranking metric's plot: a point per entry and the error bars of the three with an
    # interval (Vega's SVG marks carry their mark type as a class).
    assert v.plots_drawn(1) == 1
    assert page.locator("#ranking-plot g.mark-symbol.role-mark path").count() == 4
    assert page.locator("#ranking-plot g.mark-rule.role-mark line").count() >= 3
    expect(page.locator("#ranking-plot details summary")).to_have_text("Data (4 rows)")
    v.shot("leaderboard-ycb-mass")

    # At 1280 px the table fits: rank, covers, who, every metric and the interval; the counts
    # are behind the "every column" toggle, in a scroll box when shown.
    page.set_viewport_size({"width": 1280, "height": 900})
    missing = page.locator("table.leaderboard thead th", has_text="missing")
    expect(missing).to_be_hidden()
    box = page.locator("div.scroll")
    assert box.evaluate("e => e.scrollWidth <= e.clientWidth"), box.evaluate("e => e.scrollWidth")
    table = page.locator("table.leaderboard").bounding_box()
    assert table is not None and table["x"] + table["width"] <= 1280
    expect(page.locator("table.leaderboard thead th").nth(1)).to_have_text("covers")
    expect(rows.first.locator("td").nth(1)).to_have_text("40 of 74")
    v.shot("leaderboard-ycb-mass-1280")
    page.get_by_label("Show every column").check()
    expect(missing).to_be_visible()
    v.shot("leaderboard-ycb-mass-every-column")
    page.get_by_label("Show every column").uncheck()
    page.set_viewport_size({"width": 1366, "height": 900})

    # A modality tab, by keyboard: focus it and press Enter.
    tab = page.locator("nav.tabs").get_by_role("link", name="rgb (2)")
    tab.focus()
    page.keyboard.press("Enter")
    page.wait_for_load_state("networkidle")
    expect(page.locator('nav.tabs a[aria-current="page"]')).to_have_text("rgb (2)")
    expect(rows).to_have_count(2)
    v.plots_drawn(1)
    v.shot("leaderboard-ycb-mass-rgb")

    # A sort header: MAE, best first (the exact means), then reversed by selecting it again.
    page.locator("table.leaderboard thead").get_by_role("link", name="mae", exact=True).click()
    page.wait_for_load_state("networkidle")
    expect(page.locator('th[aria-sort="ascending"]')).to_contain_text("mae")
    expect(rows.first.locator("td").nth(2)).to_have_text("exact-vague")
    expect(page.locator('nav.tabs a[aria-current="page"]')).to_have_text("rgb (2)")
    page.locator("table.leaderboard thead").get_by_role("link", name="mae").click()
    page.wait_for_load_state("networkidle")
    expect(page.locator('th[aria-sort="descending"]')).to_contain_text("mae")
    expect(rows.last.locator("td").nth(2)).to_have_text("exact-vague")
    v.plots_drawn(1)
    v.shot("leaderboard-ycb-mass-rgb-mae-desc")

    response = v.go("/benchmark/ycb-mass?modality=smell", "leaderboard-bad-modality")
    assert response.status == 400
    page.get_by_role("link", name="Back to the ycb-mass leaderboard").click()
    page.wait_for_load_state("networkidle")
    expect(page.locator("h1")).to_have_text("ycb-mass")
    response = v.go("/benchmark/no-such-task", "leaderboard-not-found")
    assert response.status == 404
    page.get_by_role("link", name="Back to the benchmark").click()
    page.wait_for_load_state("networkidle")
    expect(page.locator("table.tasks tbody tr")).to_have_count(4)
    v.close()
