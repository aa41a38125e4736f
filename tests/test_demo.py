"""``ipalm demo`` end to end: the simulated lab through Butler, format and upload, on 3 objects."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("pybullet")

from ipalm.demo import print_report, run_demo
from ipalm.graph import open_store
from ipalm.graph.model import MeasurementFilter

pytestmark = pytest.mark.slow  # the simulated lab end to end

OBJECTS = ["005_tomato_soup_can", "061_foam_brick", "025_mug"]


def test_the_demo_uploads_what_the_lab_recorded(tmp_path: Path) -> None:
    lines: list[str] = []
    # The mug is wider than the gripper's stroke: it is looked at and measured, not weighed.
    report = run_demo(work_dir=tmp_path, objects=OBJECTS, seed=3, echo=lines.append)
    skipped = dict(report.skipped)
    assert {"025_mug weigh #0", "025_mug squeeze #0"} <= skipped.keys()
    assert "stroke" in skipped["025_mug weigh #0"]
    assert report.rejected == 0, report.rejections
    assert report.accepted >= 2 * len(OBJECTS)
    store = open_store(f"sqlite:///{tmp_path / 'ipalm.db'}", str(tmp_path / "files"))
    try:
        page = store.list_measurements(MeasurementFilter(), first=200)
        simulated = [m for m in page.items if any(e.name == "sim_panda" for e in m.setup.elements)]
        assert len(simulated) == report.accepted
        ids = {m.object_instance.dataset_id for m in simulated}
        assert ids <= set(OBJECTS) and len(ids) >= 2
        assert all(m.object_instance.dataset == "ycb" for m in simulated)
        properties = {e.property for m in simulated for e in m.estimates}
        assert {"mass", "size"} <= properties
        weighed = [m for m in simulated if any(e.property == "mass" for e in m.estimates)]
        assert all(m.sensor_outputs for m in weighed)  # the raw torque series came along
    finally:
        store.close()
    moved = [c for c in report.changes if c.moved]
    assert any(c.what.startswith("belief of") and "mass" in c.what for c in moved)
    truth = json.loads((report.experiment_dirs[0] / "truth.json").read_text())
    assert truth["truth"] and "mass_kg" in truth["truth"][0]
    out: list[str] = []
    print_report(report, out.append)
    assert out[0].startswith(f"uploaded {report.accepted} measurements")
    assert any(line.startswith("seconds:") for line in out)


def test_an_unknown_object_is_skipped_and_the_run_goes_on(tmp_path: Path) -> None:
    report = run_demo(
        work_dir=tmp_path, objects=["no_such_object", "061"], actions=["weigh"], echo=lambda _: None
    )
    assert [what for what, _ in report.skipped] == ["no_such_object"]
    assert report.accepted >= 1
    with pytest.raises(ValueError, match="unknown actions"):
        run_demo(work_dir=tmp_path, objects=["061"], actions=["dance"])


def test_ipalm_demo_on_the_command_line(tmp_path: Path) -> None:
    import subprocess
    import sys

    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "ipalm.cli",
            "demo",
            "--objects",
            "061",
            "--actions",
            "look",
            "measure_size",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        check=False,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr
    assert (
        "uploaded 3 measurements (0 already present, 0 rejected, 0 failed) of 1 objects"
        in done.stdout
    )
    assert "belief of 061_foam_brick material: no data -> foam" in done.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "ipalm.cli", "demo", "--actions", "dance", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert bad.returncode == 1 and "unknown actions ['dance']" in bad.stderr
