"""Issue 22 in headless Chromium: the "Get started" path from the home page to an
authenticated query in the playground, the copy buttons, and every page at 1280 and 390 px.

Uses ``tests/explorer/test_browser.py``'s served site and browser. Screenshots go to pytest's
tmp dir; the layout is asserted on boxes (no page wider than the window, every leaderboard
column inside its scroll box), never on pixels.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.explorer.test_browser import Visit, browser
from tests.explorer_data import Browsed, populate, seed_leaderboards

__all__ = ["browser"]  # the fixture, shared with test_browser.py

pytestmark = pytest.mark.slow


def simulated_entries(store: Any) -> None:
    """ycb-mass entries as ``ipalm bench sim`` stores them: long setup names, versions and
    algorithms (the columns that did not fit at 1280 px), one under an older release's address."""
    from ipalm.benchmark.service import submit_estimates
    from ipalm.benchmark.sim import SIM_SETUP
    from ipalm.benchmark.submissions import parse_submission, scaled_truth_csv
    from ipalm.benchmark.tasks import load_task
    from ipalm.graph.algorithms import own_algorithm

    task = load_task(store, "ycb-mass")
    for k, (noise, algorithm) in enumerate(
        [
            (1.0, own_algorithm("ipalm/sim/actions.py")),
            (2.0, "https://github.com/ipalm/ipalm/tree/v0.1.0/ipalm/sim/actions.py"),
        ]
    ):
        text = scaled_truth_csv(task, 1.0 + 0.05 * k, 0.1, objects=60)
        submit_estimates(
            store,
            task,
            parse_submission(text, task).estimates,
            setup=f"{SIM_SETUP}, noise x{noise:g}, std x2 (mis-stated on purpose)",
            algorithm=algorithm,
            version=f"noise-x{noise:g}",
            modality="multimodal",
            owner=None,
            source="simulation",
            key=f"sim:wide:{k}",
        )


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Browsed]]:
    """``test_browser.py``'s site with simulated-lab entries on the ycb-mass leaderboard."""
    from ipalm.graph.registry import open_store
    from ipalm.server.launch import serve

    tmp = tmp_path_factory.mktemp("newcomer")
    url = f"sqlite:///{tmp}/ipalm.db"
    store = open_store(url, str(tmp / "files"))
    store.setup()
    browsed = populate(store, uploads=40)
    seed_leaderboards(store)
    simulated_entries(store)
    store.close()
    with serve(url, tmp / "files") as base:
        yield base, browsed


EDITOR_VALUE = "sel => document.querySelector(sel).CodeMirror.getValue()"
RESPONSE = ".graphiql-response .CodeMirror"
HEADERS = ".graphiql-editor-tool .graphiql-editor:not(.hidden) .CodeMirror"


class Shots(Visit):
    """A ``Visit`` whose screenshots go to pytest's tmp dir."""

    def __init__(self, context: Any, base: str, folder: Path) -> None:
        super().__init__(context, base)
        self.folder = folder

    def go(self, path: str, shot: str) -> Any:
        """Load a page and wait until its scripts ran and its plots are drawn (not for the
        network to be idle, which a busy machine can delay past the timeout)."""
        response = self.page.goto(self.base + path, wait_until="load", timeout=60_000)
        self.page.wait_for_function(
            "() => [...document.querySelectorAll('div.vega')]"
            ".every(e => e.dataset.rendered || e.dataset.error)",
            timeout=60_000,
        )
        self.shot(shot)
        return response

    def shot(self, name: str) -> None:
        self.page.screenshot(path=str(self.folder / f"{name}.png"), full_page=True)


def run_query(page: Any) -> dict[str, Any]:
    """Press the playground's run button and return the parsed answer."""
    from playwright.sync_api import expect

    before = page.evaluate(EDITOR_VALUE, RESPONSE)
    page.locator("button.graphiql-execute-button").click()
    page.wait_for_function(
        "([sel, old]) => { const v = document.querySelector(sel).CodeMirror.getValue();"
        " return v && v !== old; }",
        arg=[RESPONSE, before],
        timeout=20_000,
    )
    expect(page.locator(RESPONSE)).to_be_visible()
    answer: dict[str, Any] = json.loads(page.evaluate(EDITOR_VALUE, RESPONSE))
    return answer


def test_get_started_from_the_home_page_to_an_authenticated_query(
    browser: Any, site: tuple[str, Browsed], tmp_path: Path
) -> None:
    from playwright.sync_api import expect

    base, _ = site
    v = Shots(browser, base, tmp_path)
    page = v.page
    v.go("/", "home")
    page.get_by_role("link", name="Get started").first.click()
    page.wait_for_load_state("networkidle")
    expect(page.locator("h1")).to_have_text("Get started")
    v.shot("get-started")

    # 1. Register: the playground opens with the mutation; fill in a name and run it.
    page.get_by_role("link", name=re.compile("register")).click()
    page.wait_for_load_state("networkidle")
    assert "mutation Register" in page.evaluate(EDITOR_VALUE, ".graphiql-query-editor .CodeMirror")
    page.evaluate(
        "sel => { const cm = document.querySelector(sel).CodeMirror;"
        " cm.setValue(cm.getValue().replaceAll('your-name', 'newcomer')"
        ".replace('you@example.org', 'newcomer@example.org')); }",
        ".graphiql-query-editor .CodeMirror",
    )
    registered = run_query(page)
    assert registered == {"data": {"register": {"username": "newcomer"}}}, registered
    v.shot("playground-register")

    # 2. Get a token: back to the page, the login link, run it, read the token.
    page.go_back()
    page.wait_for_load_state("networkidle")
    page.get_by_role("link", name=re.compile("login")).click()
    page.wait_for_load_state("networkidle")
    page.evaluate(
        "sel => { const cm = document.querySelector(sel).CodeMirror;"
        " cm.setValue(cm.getValue().replaceAll('your-name', 'newcomer')); }",
        ".graphiql-query-editor .CodeMirror",
    )
    token = run_query(page)["data"]["login"]["token"]
    assert token.startswith("ipalm_")

    # 3. The playground with its example; the headers tab holds the template.
    page.go_back()
    page.wait_for_load_state("networkidle")
    page.locator("#step-headers").get_by_role("link", name="Open the playground").click()
    page.wait_for_load_state("networkidle")
    example = page.evaluate(EDITOR_VALUE, ".graphiql-query-editor .CodeMirror")
    assert example.startswith("# Welcome") and "belief(objectInstance:" in example
    headers = page.evaluate(EDITOR_VALUE, HEADERS)
    assert "Bearer <paste your token here>" in headers
    # Unfilled, the template is not sent: the example runs anonymously.
    anonymous = run_query(page)
    assert "errors" not in anonymous and anonymous["data"]["me"] is None
    # Paste the token over the placeholder, by keyboard, as a person would.
    editor = page.locator(HEADERS)
    editor.click()
    page.keyboard.press("Control+A")
    page.keyboard.press("Delete")
    page.keyboard.insert_text(json.dumps({"Authorization": f"Bearer {token}"}))
    v.shot("playground-headers")

    # 4. Run the example: authenticated now.
    answer = run_query(page)
    assert "errors" not in answer, answer
    assert answer["data"]["me"]["username"] == "newcomer"
    assert answer["data"]["belief"]["measurementCount"] >= 1
    assert answer["data"]["measurements"]["totalCount"] > 0
    v.shot("playground-example")
    v.close()


def test_the_copy_buttons_copy_the_whole_id(
    browser: Any, site: tuple[str, Browsed], tmp_path: Path
) -> None:
    from playwright.sync_api import expect

    from ipalm.graph.globalids import to_global_id

    base, browsed = site
    browser.grant_permissions(["clipboard-read", "clipboard-write"], origin=base)
    v = Shots(browser, base, tmp_path)
    page = v.page
    v.go(f"/objects/{browsed.banana}", "object-ids")
    gid = to_global_id("ObjectInstance", browsed.banana)
    button = page.locator(f'button.copy[data-copy="{gid}"]')
    expect(button).to_be_visible()
    button.click()
    expect(button).to_have_attribute("data-copied", "true")
    assert page.evaluate("navigator.clipboard.readText()") == gid
    row = page.locator("table.measurements tbody tr").first.locator("button.copy")
    row.click()
    copied = page.evaluate("navigator.clipboard.readText()")
    assert re.fullmatch(r"[0-9a-f]{28}", copied)
    # The copied id opens its page, and goes into the API as it is.
    v.go(f"/measurements/{copied}", "measurement-by-copied-id")
    expect(page.locator("h1")).to_contain_text("Measurement of")
    v.close()


#: The innermost elements reaching past the window's right edge (what makes a page too wide).
WIDER_THAN_THE_WINDOW = """() => [...document.querySelectorAll('body *')]
  .filter(e => e.getBoundingClientRect().right > window.innerWidth + 1)
  .filter(e => ![...e.children].some(c => c.getBoundingClientRect().right > window.innerWidth + 1))
  .slice(0, 4)
  .map(e => e.tagName.toLowerCase() + (e.className && e.className.baseVal === undefined
    ? '.' + e.className : '') + ' ' + Math.round(e.getBoundingClientRect().right))"""

PAGES = [
    "/",
    "/get-started",
    "/objects",
    "/objects/{banana}",
    "/categories",
    "/categories/fruit",
    "/measurements/{series}",
    "/benchmark",
    "/benchmark/ycb-mass",
    "/benchmark/ycb-material",
    "/docs",
    "/docs/api",
]


@pytest.mark.parametrize("width", [1280, 390])
def test_every_page_fits_a_laptop_and_a_phone(
    browser: Any, site: tuple[str, Browsed], tmp_path: Path, width: int
) -> None:
    """No page is wider than the window; at 1280 px every leaderboard column, "missing"
    included, is inside its scroll box without scrolling; on a phone the table scrolls in
    its own box and the page does not."""
    base, browsed = site
    v = Shots(browser, base, tmp_path)
    page = v.page
    page.set_viewport_size({"width": width, "height": 900})
    wide: list[str] = []
    for path in PAGES:
        url = path.format(banana=browsed.banana, series=browsed.series_measurement)
        v.go(url, f"{width}-{url.strip('/').replace('/', '-') or 'home'}")
        if path.startswith("/benchmark/"):
            page.get_by_label("Show every column").check()
            v.shot(f"{width}-{url.strip('/').replace('/', '-')}-every-column")
            missing = page.locator("table.leaderboard thead th", has_text="missing")
            assert missing.is_visible(), url
            inside = page.evaluate(
                "() => { const box = document.querySelector('div.scroll');"
                " const b = box.getBoundingClientRect();"
                " return [...box.querySelectorAll('thead th')].every(th => {"
                " const r = th.getBoundingClientRect();"
                " return r.left >= b.left - 1 && r.right <= b.left + box.scrollWidth + 1; }); }"
            )
            assert inside, url
            if width >= 1280:
                fits = page.evaluate(
                    "() => { const box = document.querySelector('div.scroll');"
                    " return [box.scrollWidth, box.clientWidth]; }"
                )
                assert fits[0] <= fits[1], (url, fits)
        overflow = page.evaluate("() => [document.documentElement.scrollWidth, window.innerWidth]")
        if overflow[0] > overflow[1]:
            culprits = page.evaluate(WIDER_THAN_THE_WINDOW)
            wide.append(f"{url}: {overflow[0]} > {overflow[1]} ({culprits})")
    assert wide == [], wide
    v.close()
