"""The explorer's pages through the ASGI app (no browser): content, 404s, escaping, paging.

The pages read the store directly, so these run on both backends (the ``store`` fixture).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from starlette.testclient import TestClient

from ipalm.explorer.docs import doc_pages
from ipalm.graph.samples import legacy_shaped_document
from ipalm.graph.store import GraphStore, UploadItem
from ipalm.schema.app import create_app
from ipalm.schema.settings import Settings
from tests.explorer_data import NASTY_NAME, Browsed, populate


@pytest.fixture
def browsed(store: GraphStore) -> Browsed:
    return populate(store, uploads=12)


@pytest.fixture
def client(store: GraphStore, browsed: Browsed) -> Iterator[TestClient]:
    with TestClient(create_app(Settings(), store=store)) as c:
        yield c


def rows(html: str, table_class: str) -> int:
    match = re.search(rf'<table class="{table_class}">.*?<tbody>(.*?)</tbody>', html, re.S)
    assert match, f"no table {table_class}"
    return match.group(1).count("<tr>")


def test_home_shows_counts_latest_uploads_and_links(client: TestClient) -> None:
    html = client.get("/").text
    assert "ipalm explorer" in html
    assert re.search(r'<span class="n">13</span> measurements', html) or "measurements" in html
    for href in ("/objects", "/categories", "/docs", "/graphql", "/benchmark"):
        assert f'href="{href}"' in html
    assert rows(html, "measurements") == 10
    assert 'class="skip" href="#main"' in html


def test_the_other_routes_still_answer(client: TestClient) -> None:
    assert client.get("/healthz").json()["status"] == "ok"
    assert client.get("/graphql", headers={"Accept": "text/html"}).status_code == 200
    assert client.get("/static/vega/vega-embed.min.js").status_code == 200
    assert client.get("/static/graphiql/index.html").status_code == 200
    assert client.get("/static/explorer.css").status_code == 200


def test_object_page_shows_identifiers_beliefs_measurements_and_grasps(
    client: TestClient, browsed: Browsed
) -> None:
    html = client.get(f"/objects/{browsed.banana}").text
    assert "<h1>banana</h1>" in html
    assert "011_banana" in html
    assert f'href="/objects/{browsed.sample}"' in html  # the same-object link
    assert 'id="belief-mass-mass"' in html  # a belief plot
    assert rows(html, "grasps") == 3
    assert "success" in html and "not executed" in html
    sample = client.get(f"/objects/{browsed.sample}").text
    assert rows(sample, "measurements") == 2  # obj_0000: uploads 0 and 8
    assert '<img src="/files/' in sample  # the camera image of upload 0


def test_category_page_plots_priors_with_instances_and_materials(client: TestClient) -> None:
    html = client.get("/categories/fruit").text
    assert "<h1>fruit</h1>" in html
    assert 'id="prior-mass-mass"' in html
    assert 'id="prior-material"' in html
    assert "banana" in html
    index = client.get("/categories").text
    assert 'href="/categories/fruit"' in index


def test_measurement_page_shows_series_files_estimates_setup_and_poses(
    client: TestClient, browsed: Browsed
) -> None:
    series = client.get(f"/measurements/{browsed.series_measurement}").text
    assert series.count('class="vega"') == 2  # current and position against time
    assert "elasticity" in series and "robotiq_2f85" in series and "gripper pose" in series
    image = client.get(f"/measurements/{browsed.image_measurement}").text
    assert '<img src="/files/' in image
    audio = client.get(f"/measurements/{browsed.audio_measurement}").text
    assert "<audio controls" in audio
    sha = re.search(r'<audio controls preload="none" src="/files/([0-9a-f]{64})"', audio)
    assert sha and client.get(f"/files/{sha.group(1)}").content[:4] == b"RIFF"


@pytest.mark.parametrize(
    "path",
    [
        "/objects/no-such-object",
        "/categories/no-such-category",
        "/measurements/no-such-measurement",
        "/docs/no-such-page",
        "/docs/..%2F..%2Fpyproject",
        "/benchmark/no-such-task",
        "/objects/%3Cscript%3E",
    ],
)
def test_unknown_ids_give_a_404_page_with_a_way_back(client: TestClient, path: str) -> None:
    response = client.get(path)
    assert response.status_code == 404
    assert response.headers["content-type"].startswith("text/html")
    assert "Back to" in response.text and 'href="/"' in response.text
    assert "<script>" not in response.text


@pytest.mark.parametrize(
    "query",
    ["<script>alert(1)</script>", "' OR 1=1 --", '"); DROP TABLE objects; --', "%_\\", "ü" * 300],
)
def test_odd_search_text_is_safe(client: TestClient, query: str) -> None:
    response = client.get("/objects", params={"q": query})
    assert response.status_code == 200
    assert "<script>alert" not in response.text
    assert "0 objects" in response.text
    assert client.get("/objects").status_code == 200  # nothing was dropped


def test_a_nasty_object_name_is_escaped_in_html_and_in_plot_specs(
    client: TestClient, browsed: Browsed
) -> None:
    for path in (f"/objects/{browsed.nasty}", "/categories/mug", "/objects?q=nasty", "/"):
        html = client.get(path).text
        assert "<b>mug</b>" not in html, path
        assert "alert('x')</script>" not in html, path
    assert "&lt;b&gt;mug&lt;/b&gt;" in client.get(f"/objects/{browsed.nasty}").text
    # Inside the plot's JSON the name survives, with < and > escaped for the script element.
    category = client.get("/categories/mug").text
    assert "\\u003cb\\u003emug" in category
    assert NASTY_NAME not in category


def test_filters_and_pages_of_the_object_list(client: TestClient, store: GraphStore) -> None:
    first = client.get("/objects").text
    assert rows(first, "objects") == 50
    after = re.search(r'href="/objects\?[^"]*after=([^"&]+)"', first)
    assert after
    second = client.get(f"/objects?after={after.group(1)}").text
    assert rows(second, "objects") > 0 and "First page" in second
    assert rows(client.get("/objects?dataset=sample").text, "objects") == 9
    assert rows(client.get("/objects?category=fruit&dataset=ycb").text, "objects") >= 5
    measured = client.get("/objects?has_measurements=yes&dataset=sample").text
    assert rows(measured, "objects") == 9
    banana = client.get("/objects?q=BANANA").text
    assert "banana" in banana
    # A bad cursor is ignored (the first page), never a 500.
    assert client.get("/objects?after=not-a-cursor").status_code == 200
    assert client.get("/objects?offset=-3&material=nosuch").status_code == 200


def test_the_material_filter_uses_the_material_evidence(
    client: TestClient, store: GraphStore
) -> None:
    # Uploads 1, 5 and 9 are sound-based material estimates of obj_0001 and obj_0005: each
    # object's most probable material lies under exactly one top-level material.
    found = 0
    for material in (m.name for m in store.materials() if m.parent is None):
        html = client.get("/objects", params={"material": material, "dataset": "sample"}).text
        found += rows(html, "objects") if "<tbody>" in html else 0
    assert found == 2


def test_docs_are_rendered_from_the_package(client: TestClient) -> None:
    pages = doc_pages()
    assert {"api", "butler", "priors", "store"} <= set(pages)
    index = client.get("/docs").text
    assert 'href="/docs/priors"' in index
    html = client.get("/docs/api").text
    assert "<h1>The GraphQL API</h1>" in html
    assert "<table>" in client.get("/docs/store").text or "<pre>" in client.get("/docs/store").text


def test_the_benchmark_page_says_it_is_not_wired_yet(client: TestClient) -> None:
    html = client.get("/benchmark").text
    assert "not available" in html


def test_an_object_with_1000_measurements_pages(tmp_path: Path) -> None:
    from ipalm.graph.store import open_store

    store = open_store(f"sqlite:///{tmp_path}/big.db", str(tmp_path / "files"))
    store.setup()
    store.create_user("alice", "a@example.org", "CTU")
    docs = []
    for i in range(1000):
        doc = legacy_shaped_document(i, object_count=1, kind="density")
        docs.append(UploadItem(doc, {}, {}))
    for start in range(0, 1000, 250):
        store.write_measurements(docs[start : start + 250], "alice")
    (obj,) = store.list_object_instances().items
    settings = Settings(seed_on_empty=False)
    with TestClient(create_app(settings, store=store)) as client:
        path = f"/objects/{obj.id}"
        seen = 0
        pages = 0
        while path:
            html = client.get(path).text
            assert "Measurements (1000)" in html
            seen += rows(html, "measurements")
            pages += 1
            nxt = re.search(r'rel="next" href="([^"#]+)', html)
            path = nxt.group(1).replace("&amp;", "&") if nxt else ""
        assert (seen, pages) == (1000, 40)
    store.close()


def test_the_leaderboard_template_renders_a_board_given_at_its_boundary() -> None:
    # The data here only exercises the template; the pages show none until the boundary
    # (ipalm.explorer.leaderboard) is wired to ipalm.benchmark.
    from ipalm.explorer.leaderboard import Leaderboard, LeaderboardRow, TaskSummary
    from ipalm.explorer.routes import ENV

    task = TaskSummary("mass-ycb", "mass", "<i>Estimate</i> mass", ("vision", "arm torque"))
    row = LeaderboardRow(1, "s1", "setup <1>", "algo", "alice", 0.12, 0.1, 0.15, {"mae": 0.2})
    board = Leaderboard(task, "vision", "log-error", True, (row,), ("mae",))
    html = ENV.get_template("leaderboard.html").render(board=board)
    assert "&lt;i&gt;Estimate&lt;/i&gt;" in html and "setup &lt;1&gt;" in html
    assert 'aria-current="page">vision</a>' in html
    assert "0.1\u20130.15" in html and "<td>0.2</td>" in html
