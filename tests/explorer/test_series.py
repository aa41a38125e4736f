"""A long series on the explorer: a small page with an envelope plot, the whole as a download."""

from __future__ import annotations

import csv
import io
import re

import pytest
from starlette.testclient import TestClient

from ipalm.explorer.plots import SERIES_PLOT_POINTS
from ipalm.graph.store import GraphStore
from ipalm.schema.settings import Settings
from ipalm.server.app import create_app


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_a_long_series_is_plotted_small_and_downloaded_whole(bare_store: GraphStore) -> None:
    samples = 300_000
    values = [float(i % 1000) for i in range(samples)]
    values[123_457] = 5000.0  # one spike the envelope must keep
    bare_store.create_user("lab", "lab@example.org", "Lab")
    result = bare_store.write_measurement(
        {
            "upload_id": "long",
            "object_instance": {"maker": "lab", "common_name": "cup", "category": "cup"},
            "setup": [{"type": "sensor", "name": "mic"}],
            "sensor_outputs": [{"sensor": "mic", "quantity": "pressure", "values": values}],
            "estimates": [
                {"property": "mass", "elements": [{"mean": 10.0, "std": 1.0, "unit": "g"}]}
            ],
        },
        "lab",
    )
    with TestClient(create_app(Settings(seed_on_empty=False), store=bare_store)) as client:
        page = client.get(f"/measurements/{result.measurement_id}")
        assert page.status_code == 200
        assert len(page.content) < 1_000_000  # 300,000 samples once made ~18 MB of HTML
        assert f"{samples} samples" in page.text and "the full series is a download" in page.text
        assert "5000" in page.text  # the spike survives the envelope
        points = re.findall(r'"series":\s*"pressure"', page.text)
        assert 0 < len(points) <= SERIES_PLOT_POINTS
        link = f"/measurements/{result.measurement_id}/series/0.csv"
        assert f'href="{link}"' in page.text
        download = client.get(link)
        assert download.status_code == 200
        assert download.headers["content-type"].startswith("text/csv")
        assert "attachment" in download.headers["content-disposition"]
        rows = list(csv.reader(io.StringIO(download.text)))
        assert rows[0] == ["sample", "pressure"] and len(rows) == samples + 1
        assert rows[123_458] == ["123457", "5000.0"]
        assert client.get(f"/measurements/{result.measurement_id}/series/7.csv").status_code == 404
        assert client.get("/measurements/nope/series/0.csv").status_code == 404
