"""``ipalm format`` on the simulated lab's own layout, and its output sent as docs/api.md's curl
example does (issue 22): the formatter finds the experiments or says why not, and the server
reads a formatted bundle as its document."""

from __future__ import annotations

import json
import re
from pathlib import Path

from starlette.testclient import TestClient

from ipalm.graph.store import GraphStore
from ipalm.schema import auth
from ipalm.schema.settings import Settings
from ipalm.server.app import create_app
from tests.cli_runner import run_ipalm

DOCS = Path(__file__).resolve().parents[2] / "docs"
#: The simulated lab's setup.json (``ipalm.sim.lab.SETUP`` without importing the sim).
SETUP = {
    "arm": "sim_panda",
    "gripper": "sim_robotiq_2f85",
    "camera": "sim_d435",
    "microphone": "",
    "algorithm": "https://github.com/ipalm/ipalm/tree/v0.1.0/ipalm/sim/actions.py",
}
PNG = b"\x89PNG\r\n\x1a\n" + b"\x00" * 32


def lab_folder(root: Path) -> Path:
    """A folder as ``ipalm demo`` leaves it: ``lab/`` holds setup.json beside experiment_*."""
    lab = root / "ipalm-demo" / "lab"
    experiment = lab / "experiment_2026_01_01_00_00_00"
    data = experiment / "mass_0" / "data"
    data.mkdir(parents=True)
    for folder in (lab, experiment):
        (folder / "setup.json").write_text(json.dumps(SETUP))
    (data / "measurement.json").write_text(
        json.dumps(
            {
                "property_name": "mass",
                "measurement_type": "continuous",
                "params": {"mean": 0.0689, "std": 0.0009},
                "units": "kg",
                "repository": SETUP["algorithm"],
            }
        )
    )
    (data / "object_context.json").write_text(
        json.dumps({"dataset": "ycb", "dataset_id": "061_foam_brick", "category": "brick"})
    )
    (data / "img.png").write_bytes(PNG)
    return lab


def test_format_finds_the_experiments_of_the_demo_folders(tmp_path: Path) -> None:
    lab = lab_folder(tmp_path)
    for given in (lab, lab.parent):  # the session folder, and the demo's work folder
        out = tmp_path / f"out-{given.name}"
        done = run_ipalm("format", str(given), "--out", str(out))
        assert done.returncode == 0, done.stdout + done.stderr
        assert "formatted 1, could not format 0" in done.stdout
        assert len(list(out.glob("upload_*.json"))) == 1


def test_format_says_why_it_finds_nothing(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    (empty / "notes").mkdir(parents=True)
    setup_only = tmp_path / "setup-only"
    setup_only.mkdir()
    (setup_only / "setup.json").write_text(json.dumps(SETUP))
    done = run_ipalm("format", str(empty), str(setup_only), str(tmp_path / "missing"))
    assert done.returncode == 1
    assert "formatted 0, could not format 3" in done.stdout
    assert f"no experiment folder in {empty} nor in its sub-folders" in done.stderr
    assert "session folder holds experiment_* folders" in done.stderr
    assert f"{setup_only} has a setup.json but no <property>_<k>/data/ folder" in done.stderr
    assert f"{tmp_path / 'missing'} does not exist" in done.stderr


def curl_example() -> tuple[dict[str, str], str, str]:
    """The headers, operations and map of docs/api.md's curl upload (``doc.json`` left in)."""
    text = (DOCS / "api.md").read_text("utf-8")
    found = re.search(r"```sh\n(curl http://127\.0\.0\.1:8000/graphql .*?)```", text, re.S)
    assert found, "docs/api.md has no curl upload example"
    command = found.group(1).replace("\\\n", " ")
    headers = dict(
        h.split(": ", 1) for h in re.findall(r'-H "([^"]+)"', command)
    )  # fmt: skip
    operations = re.search(r"-F operations='(.*?)' +-F map=", command, re.S)
    mapping = re.search(r"-F map='(.*?)'", command)
    assert operations and mapping and "-F 0=@img.png" in command
    return headers, operations.group(1), mapping.group(1)


def test_a_formatted_file_uploads_as_the_docs_curl_example_sends_it(
    bare_store: GraphStore, tmp_path: Path
) -> None:
    lab = lab_folder(tmp_path)
    out = tmp_path / "out"
    assert run_ipalm("format", str(lab), "--out", str(out)).returncode == 0
    (bundle_path,) = out.glob("upload_*.json")
    bundle = json.loads(bundle_path.read_text("utf-8"))
    assert {"ipalm_upload", "document", "files"} <= bundle.keys()
    bare_store.create_user("lab", "lab@example.org", "Lab")
    token = auth.new_token()
    bare_store.create_token("lab", auth.token_hash(token))
    headers, operations, mapping = curl_example()
    # What the shell makes of '"$(cat doc.json)"': the file's text, spliced into the JSON.
    operations = operations.replace("'\"$(cat doc.json)\"'", bundle_path.read_text("utf-8"))
    headers = {k: v.replace("$IPALM_TOKEN", token) for k, v in headers.items()}
    app = create_app(Settings(seed_on_empty=False), store=bare_store)
    with TestClient(app) as client:
        response = client.post(
            "/graphql",
            headers=headers,
            data={"operations": operations, "map": mapping},
            files={"0": ("img.png", PNG, "application/octet-stream")},
        )
    assert response.status_code == 200
    body = response.json()
    assert "errors" not in body, body
    answer = body["data"]["uploadMeasurement"]
    assert answer["accepted"] and answer["created"]
    (stored,) = bare_store.list_measurements(first=10).items
    assert stored.upload_id == bundle["document"]["upload_id"]
    assert stored.image is not None and stored.image.size == len(PNG)


BATCH = (
    "mutation B($uploads: [UploadInput!]!) { uploadMeasurements(uploads: $uploads) {"
    " accepted uploadId errors { path message } } }"
)


def test_a_refused_bundle_in_a_batch_names_its_documents_upload_id(
    bare_store: GraphStore, tmp_path: Path
) -> None:
    lab = lab_folder(tmp_path)
    assert run_ipalm("format", str(lab), "--out", str(tmp_path / "out")).returncode == 0
    (bundle_path,) = (tmp_path / "out").glob("upload_*.json")
    bundle = json.loads(bundle_path.read_text("utf-8"))
    bundle["document"]["estimates"][0]["elements"][0]["mean"] = "heavy"
    bare_store.create_user("lab", "lab@example.org", "Lab")
    token = auth.new_token()
    bare_store.create_token("lab", auth.token_hash(token))
    app = create_app(Settings(seed_on_empty=False), store=bare_store)
    with TestClient(app) as client:
        response = client.post(
            "/graphql",
            headers={"Authorization": f"Bearer {token}"},
            json={"query": BATCH, "variables": {"uploads": [{"document": bundle}]}},
        )
    (result,) = response.json()["data"]["uploadMeasurements"]
    assert not result["accepted"]
    assert result["uploadId"] == bundle["document"]["upload_id"]
    assert [e["path"] for e in result["errors"]] == ["document.estimates[0].elements[0].mean"]
