"""Butler: record experiments, format them into upload documents, upload them, import 2022 files.

The recorder (``ipalm.ingest.recorder``) imports only the standard library and runs on
Python 3.8; the rest runs where the experiment folders are.
"""

from ipalm.ingest.formatting import FormatReport, format_experiment, format_experiments
from ipalm.ingest.legacy import convert_legacy, load_legacy_json
from ipalm.ingest.postprocess import change_experiment_jsons
from ipalm.ingest.recorder import (
    Butler,
    add_measurement_img,
    add_measurement_png,
    add_object_context,
    add_tmp_files,
)
from ipalm.ingest.sources import prepare
from ipalm.ingest.uploader import PreparedDocument, Uploader, UploadSummary

__all__ = [
    "Butler",
    "FormatReport",
    "PreparedDocument",
    "UploadSummary",
    "Uploader",
    "add_measurement_img",
    "add_measurement_png",
    "add_object_context",
    "add_tmp_files",
    "change_experiment_jsons",
    "convert_legacy",
    "format_experiment",
    "format_experiments",
    "load_legacy_json",
    "prepare",
]
