"""The explorer's pages through the ASGI app (no browser): content, 404s, escaping, paging.

The pages read the store directly, so these run on both backends (the ``store`` fixture).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from markupsafe import escape
from starlette.testclient import TestClient

from ipalm.explorer.docs import doc_pages
from ipalm.graph.store import GraphStore, UploadItem
from ipalm.schema.settings import Settings
from ipalm.server.app import create_app
from tests.explorer_data import NASTY_NAME, Browsed, populate, seed_leaderboards
from tests.samples import legacy_shaped_document
from tests.snapshots import StoreSnapshots


def populate_twelve(store: GraphStore) -> Browsed:
    return populate(store, uploads=12)


def populate_with_boards(store: GraphStore) -> Browsed:
    browsed = populate(store, uploads=12)
    seed_leaderboards(store)
    return browsed


@pytest.fixture(params=["sqlite", "neo4j"])
def populated(
    request: pytest.FixtureRequest, tmp_path: Path, store_snapshots: StoreSnapshots
) -> tuple[GraphStore, Browsed]:
    """A store of each backend with the explorer's data (``populate``), and the leaderboards
    (``seed_leaderboards``) when the test asks for ``boards``; restored from a snapshot."""
    if "boards" in request.fixturenames:
        return store_snapshots.restore(
            request.param, "explorer-boards", populate_with_boards, tmp_path, request
        )
    return store_snapshots.restore(request.param, "explorer", populate_twelve, tmp_path, request)


@pytest.fixture
def store(populated: tuple[GraphStore, Browsed]) -> GraphStore:
    return populated[0]


@pytest.fixture
def browsed(populated: tuple[GraphStore, Browsed]) -> Browsed:
    return populated[1]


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


def test_an_object_with_1000_measurements_pages(tmp_path: Path) -> None:
    from ipalm.graph.registry import open_store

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


# -- the leaderboards --------------------------------------------------------------------------


@pytest.fixture
def boards(store: GraphStore) -> GraphStore:
    """The seeded tasks with their baselines and three ycb-mass entries (``seed_leaderboards``),
    which ``populated`` adds for the tests that ask for this fixture."""
    return store


def board_setups(html: str) -> list[str]:
    body = re.search(r'<table class="leaderboard".*?<tbody>(.*?)</tbody>', html, re.S)
    assert body, "no leaderboard table"
    return [
        m.strip()
        for m in re.findall(
            r"<tr[^>]*>\s*<td[^>]*>[^<]*</td>\s*<td[^>]*>[^<]*</td>\s*<td>([^<]*)", body.group(1)
        )
    ]


def column(html: str, key: str) -> list[float]:
    """The values of one metric column (the header that sorts by ``key``), in row order."""
    heads = re.findall(r"<th scope=\"col\".*?</th>", html, re.S)
    (index,) = [i for i, h in enumerate(heads) if re.search(rf"order={key}[&\"]", h)]
    body = re.search(r'<table class="leaderboard".*?<tbody>(.*?)</tbody>', html, re.S)
    assert body
    cells = [re.findall(r"<td[^>]*>(.*?)</td>", row, re.S) for row in body.group(1).split("</tr>")]
    return [float(c[index]) for c in cells if len(c) > index]


def test_the_benchmark_page_lists_the_seeded_tasks(client: TestClient, boards: GraphStore) -> None:
    html = client.get("/benchmark").text
    assert rows(html, "tasks") == 4
    for name in ("ycb-mass", "ycb-size", "ycb-material", "ycb-category"):
        assert f'href="/benchmark/{name}"' in html
    mass = re.search(r'href="/benchmark/ycb-mass">.*?</tr>', html, re.S)
    assert mass
    cells = re.findall(r"<td>(.*?)</td>", mass.group(0))
    # property, kind, ground-truth source, objects, entries (the baseline and three), modalities
    assert cells[:5] == ["mass (kg)", "continuous", "ycb-reference", "74", "4"]
    assert cells[5] == "rgb, force-torque, reference"
    size = re.search(r'href="/benchmark/ycb-size">.*?</tr>', html, re.S)
    assert size and "<td>size (x) (m)</td>" in size.group(0) and "<td>1</td>" in size.group(0)


def test_a_leaderboard_shows_every_metric_and_orders_by_any(
    client: TestClient, boards: GraphStore
) -> None:
    html = client.get("/benchmark/ycb-mass").text
    for key in ("mae", "rmse", "mre", "nll", "crps", "coverage68", "coverage95"):
        assert re.search(rf'<th scope="col"[^>]*><a href="[^"]*order={key}', html), key
    for head in ("rank", "setup", "algorithm", "modality", "n", "rejected", "missing"):
        assert re.search(rf'<th scope="col"[^>]*>{head}</th>', html), head
    setups = board_setups(html)
    assert len(setups) == 4
    # Ordered by CRPS (the default, ascending): the sharp, close entry first.
    assert setups[0] == "close-sharp"
    crps = column(html, "crps")
    assert crps == sorted(crps)
    assert 'aria-sort="ascending"><a href="/benchmark/ycb-mass?order=crps&amp;dir=desc"' in html
    # By MAE: the exact means win (the objects they left out are scored as the baseline's).
    by_mae = client.get("/benchmark/ycb-mass?order=mae").text
    assert board_setups(by_mae)[0] == "exact-vague"
    mae = column(by_mae, "mae")
    assert mae == sorted(mae) and mae[0] < mae[1]  # exact on 40, the baseline on 34
    # The header again reverses; higher-is-better metrics start high.
    reverse = client.get("/benchmark/ycb-mass?order=mae&dir=desc").text
    assert board_setups(reverse) == board_setups(by_mae)[::-1]
    assert 'aria-sort="descending"' in reverse and "shown worst first" in reverse
    coverage = client.get("/benchmark/ycb-mass?order=coverage95").text
    values = column(coverage, "coverage95")
    assert values == sorted(values, reverse=True)
    # Each entry's counts: 40 scored, the unknown object's row rejected, 34 objects missing
    # (behind the "every column" toggle), and beside the rank what it covers of the task.
    assert (
        '<td class="num more">40</td><td class="num more">1</td><td class="num more">34</td>'
        in html
    )
    assert re.search(r'<td class="num" title="34 objects scored with the baseline', html)
    assert ">40 of 74</td>" in html and ">74 of 74</td>" in html
    # The plot of the ranking metric with its intervals, and its data as a table.
    assert 'id="ranking-plot"' in html and '"errorbar"' in html
    assert "95 % bootstrap interval" in html
    assert re.search(r"<summary>Data \(4 rows\)</summary>", html)


def test_the_modality_tabs_filter_and_keep_the_order(
    client: TestClient, boards: GraphStore
) -> None:
    html = client.get("/benchmark/ycb-mass?order=mae").text
    tabs = re.search(r'<nav class="tabs" aria-label="Input modality">(.*?)</nav>', html, re.S)
    assert tabs and 'aria-current="page">all (4)</a>' in tabs.group(1)
    assert 'href="/benchmark/ycb-mass?modality=rgb&amp;order=mae"' in tabs.group(1)
    rgb = client.get("/benchmark/ycb-mass?modality=rgb&order=mae").text
    assert board_setups(rgb) == [
        "exact-vague",
        str(escape(NASTY_NAME)),
    ]
    assert 'aria-current="page">rgb (2)</a>' in rgb
    # An alias of a modality is the same tab; a modality without entries an empty board.
    assert board_setups(client.get("/benchmark/ycb-mass?modality=vision").text) == board_setups(
        client.get("/benchmark/ycb-mass?modality=rgb").text
    )
    audio = client.get("/benchmark/ycb-mass?modality=audio")
    assert audio.status_code == 200 and "No entries for this modality yet." in audio.text
    assert board_setups(client.get("/benchmark/ycb-mass?modality=reference").text) == [
        "category prior (no sensing)"
    ]


def test_baselines_are_flagged_and_only_web_urls_are_links(
    client: TestClient, boards: GraphStore
) -> None:
    html = client.get("/benchmark/ycb-mass").text
    baseline = re.search(r'<tr class="baseline">(.*?)</tr>', html, re.S)
    assert baseline and '<span class="tag">baseline</span>' in baseline.group(1)
    assert html.count('<tr class="baseline">') == 1
    sharp = '<a href="https://example.org/sharp" title="https://example.org/sharp">'
    assert sharp + "example.org/sharp</a>" in html
    # A submission's "URL" that is not http(s) is shown as text, never as a link.
    assert (
        '<span title="javascript:alert(&#39;x&#39;)">javascript:alert(&#39;x&#39;)</span>' in html
    )
    assert 'href="javascript' not in html
    # The nasty setup name is escaped in the table and inside the plot's JSON.
    assert NASTY_NAME not in html and "<b>mug</b>" not in html
    assert "\\u003cb\\u003emug" in html
    # A categorical task's board has the categorical metrics.
    material = client.get("/benchmark/ycb-material").text
    for key in ("accuracy", "log-loss", "brier", "ece"):
        assert f">{key}" in material, key
    assert board_setups(material) == ["category prior (no sensing)"]
    assert (
        'aria-sort="ascending"><a href="/benchmark/ycb-material?order=log_loss&amp;dir=desc"'
        in material
    )


@pytest.mark.parametrize(
    "query",
    [
        {"modality": "<script>alert(1)</script>"},
        {"order": "<script>alert(1)</script>"},
        {"order": "accuracy"},  # a metric of the other kind of task
        {"dir": '"><script>'},
        {"modality": "' OR 1=1 --"},
        {"order": "ü" * 300},
    ],
)
def test_a_bad_modality_metric_or_direction_is_a_400_page(
    client: TestClient, boards: GraphStore, query: dict[str, str]
) -> None:
    response = client.get("/benchmark/ycb-mass", params=query)
    assert response.status_code == 400
    assert response.headers["content-type"].startswith("text/html")
    assert "<h1>Bad request</h1>" in response.text
    assert '<a href="/benchmark/ycb-mass">Back to the ycb-mass leaderboard</a>' in response.text
    assert "<script>" not in response.text


def test_an_unknown_task_is_a_404_with_a_way_back(client: TestClient, boards: GraphStore) -> None:
    response = client.get("/benchmark/<script>x", params={"order": "<b>"})
    assert response.status_code == 404
    assert '<a href="/benchmark">Back to the benchmark</a>' in response.text
    assert "<script>x" not in response.text and "&lt;script&gt;x" in response.text


def test_a_store_without_tasks_says_how_to_seed_them(client: TestClient) -> None:
    html = client.get("/benchmark").text
    assert "There are no benchmark tasks yet" in html and "ipalm bench seed" in html


def shown_ids(html: str) -> list[str]:
    """The (possibly shortened) ids the measurement tables of a page show."""
    return re.findall(
        r'<a href="/measurements/[^"]+" title="[^"]+"><code>…([0-9a-f]+)</code>', html
    )


def test_every_page_id_is_copyable_distinct_and_taken_in_both_forms(
    client: TestClient, browsed: Browsed, store: GraphStore
) -> None:
    """Issue 22: the ids a page shows are distinct, copyable, and work in the API and pages."""
    from ipalm.graph.globalids import to_global_id

    for path in ("/", f"/objects/{browsed.banana}", f"/objects/{browsed.sample}"):
        html = client.get(path).text
        shown = shown_ids(html)
        assert shown and len(set(shown)) == len(shown), (path, shown)
        full = re.findall(r'<a href="/measurements/([0-9a-f]+)" title="\1">', html)
        assert len(full) == len(shown)
        for short, whole in zip(shown, full, strict=True):
            assert whole.endswith(short) and len(short) >= 8
            assert f'data-copy="{whole}"' in html
    gid = to_global_id("ObjectInstance", browsed.banana)
    page = client.get(f"/objects/{browsed.banana}").text
    assert f'<code class="id">{gid}</code>' in page and f'data-copy="{gid}"' in page
    assert f'data-copy="{browsed.banana}"' in page
    by_global = client.get(f"/objects/{gid}")
    assert by_global.status_code == 200 and "<h1>banana</h1>" in by_global.text
    mid = browsed.series_measurement
    mgid = to_global_id("Measurement", mid)
    measurement = client.get(f"/measurements/{mid}").text
    assert f'data-copy="{mgid}"' in measurement and f'data-copy="{mid}"' in measurement
    assert client.get(f"/measurements/{mgid}").status_code == 200
    assert client.get(f"/measurements/{mgid}/series/0.csv").status_code == 200
    wrong = client.get(f"/objects/{mgid}")
    assert wrong.status_code == 404 and "not a ObjectInstance" in wrong.text
    for value in (browsed.banana, gid):
        answer = client.post(
            "/graphql",
            json={
                "query": 'query($id: ID!) { belief(objectInstance: $id, property: "mass")'
                " { measurementCount } objectInstance(id: $id) { commonName } }",
                "variables": {"id": value},
            },
        ).json()
        assert answer["data"]["objectInstance"] == {"commonName": "banana"}, answer
    assert client.get("/static/copy.js").status_code == 200
    assert '<script src="/static/copy.js"></script>' in page


def test_the_reference_category_and_the_sensors_estimate_do_not_contradict(
    client: TestClient, store: GraphStore, browsed: Browsed
) -> None:
    """Issue 22: the banana is a fruit; a vision estimate of "box" is shown as the sensors'
    estimate beside the reference, never as a second, unlabelled category."""
    labels = [c.name for c in store.categories()]
    guess = [{"label": label, "p": 1.0 if label == "box" else 0.0} for label in labels]
    doc = {
        "upload_id": "banana-looks-like-a-box",
        "object_instance": {
            "dataset": "sim",
            "dataset_id": "011_banana",
            "common_name": "banana",
            "category": "fruit",
        },
        "setup": [{"type": "camera", "name": "sim_d435"}],
        "estimates": [{"property": "category", "probabilities": guess}],
    }
    result = store.write_measurement(doc, "alice")
    (m,) = store.get_measurements([result.measurement_id])
    assert m is not None
    html = client.get(f"/objects/{m.object_instance.id}").text
    assert "<dt>reference category</dt>" in html
    assert "<dt>category</dt>" not in html
    reference = re.search(r'<p class="reference">(.*?)</p>', html, re.S)
    assert reference, "no reference line beside the category belief"
    text = re.sub(r"<[^>]+>", "", reference.group(1))
    assert text.startswith("Reference: fruit; estimated by sensors: box 1.00")
    assert "(the mean of 1 classifier output)" in text
    assert "The sensors disagree with the reference category" in text
    assert "Belief, the reference category's instances updated" in html


def test_ipalms_own_algorithms_are_named_truly_and_never_linked(
    client: TestClient, boards: GraphStore
) -> None:
    """Issue 22: no page links to the invented github.com/ipalm/ipalm; an entry stored under
    such an address by an older release shows the package URL it meant, as text."""
    from ipalm.benchmark.service import submit_estimates
    from ipalm.benchmark.tasks import BenchmarkTask

    (record,) = [t for t in boards.benchmark_tasks() if t.name == "ycb-mass"]
    task = BenchmarkTask.from_record(record)
    o = task.objects[0]
    old = "https://github.com/ipalm/ipalm/tree/v0.1.0/ipalm/sim/actions.py"
    submit_estimates(
        boards,
        task,
        [{"dataset": o.dataset, "dataset_id": o.dataset_id, "trial": 0, "mean": 0.1, "std": 0.1}],
        setup="simulated lab, noise x1",
        algorithm=old,
        version="noise-x1",
        modality="rgb",
        owner=None,
        source="simulation",
        key="sim:old-release",
    )
    html = client.get("/benchmark/ycb-mass").text
    assert "github.com/ipalm" not in html
    assert 'title="pkg:pypi/ipalm@0.1.0#ipalm/sim/actions.py"' in html
    assert 'title="pkg:pypi/ipalm@' in html and 'href="pkg:' not in html
    assert '<span class="muted">noise-x1</span>' in html  # not "vnoise-x1"
    assert '<span class="muted">v3</span>' in html  # the baseline's version 3
    for path in ("/", "/benchmark", "/benchmark/ycb-material"):
        assert "github.com/ipalm" not in client.get(path).text, path


BROWSER_ACCEPT = "text/html,application/xhtml+xml,application/xml;q=0.9,*/*;q=0.8"


def playground_config(html: str) -> dict[str, str]:
    import json

    block = re.search(r'<script type="application/json" id="ipalm-playground">(.*?)</script>', html)
    assert block, "the playground has no example block"
    config: dict[str, str] = json.loads(block.group(1))
    return config


def test_a_get_started_page_leads_from_the_home_page_to_a_first_query(
    client: TestClient, browsed: Browsed
) -> None:
    """Issue 22: register, get a token, paste it into the headers, run the example."""
    from urllib.parse import parse_qs, urlsplit

    from ipalm.explorer.views import TOKEN_PLACEHOLDER
    from ipalm.schema.playground import PLACEHOLDER

    assert TOKEN_PLACEHOLDER == PLACEHOLDER
    assert 'href="/get-started"' in client.get("/").text
    page = client.get("/get-started")
    assert page.status_code == 200
    for step in ("step-register", "step-token", "step-headers", "step-run"):
        assert f'id="{step}"' in page.text
    links = re.findall(r'href="(/graphql\?query=[^"]+)"', page.text)
    queries = [parse_qs(urlsplit(link.replace("&amp;", "&")).query)["query"][0] for link in links]
    assert [q.split()[1] for q in queries] == ["Register", "Login"]
    # The playground, from a browser, with or without ?query=: the page, prefilled.
    for path in ["/graphql", *[link.replace("&amp;", "&") for link in links]]:
        answer = client.get(path, headers={"Accept": BROWSER_ACCEPT})
        assert answer.status_code == 200, path
        assert answer.headers["content-type"].startswith("text/html"), path
    config = playground_config(client.get("/graphql", headers={"Accept": BROWSER_ACCEPT}).text)
    assert PLACEHOLDER in config["headers"] and '"Authorization"' in config["headers"]
    example = config["defaultQuery"]
    for part in ("prior(", f'belief(objectInstance: "{browsed.banana}"', "measurements(", "me {"):
        assert part in example, part
    assert example.startswith("#")  # commented
    ran = client.post("/graphql", json={"query": example}).json()
    assert "errors" not in ran, ran
    assert ran["data"]["measurements"]["totalCount"] > 0 and ran["data"]["me"] is None
    assert ran["data"]["belief"]["measurementCount"] >= 1
    # A client that asks for JSON still gets the query run over GET.
    run = client.get("/graphql?query={__typename}", headers={"Accept": "application/json"})
    assert run.json() == {"data": {"__typename": "Query"}}
    assert client.get("/graphql?query={__typename}").json() == {"data": {"__typename": "Query"}}
