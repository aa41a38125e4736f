"""What ``ipalm upload`` accepts: experiment folders, formatted documents, 2022 upload files.

A formatted document (what ``ipalm format`` writes) is a JSON "bundle":
``{"ipalm_upload": 1, "document": {...}, "files": {name: path}, "source": ..., "notes": [...]}``,
with file paths relative to the bundle's folder. A 2022 upload file is recognised by its
``measurement`` key and converted with ``ipalm.ingest.legacy``; the files it names are looked
for beside it.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ipalm.graph.documents import BUNDLE_VERSION
from ipalm.graph.errors import DocumentError, FieldError
from ipalm.ingest.formatting import experiment_folders, format_experiments
from ipalm.ingest.legacy import (
    FolderListing,
    convert_legacy,
    find_files_beside,
    list_folder,
    load_legacy_json,
)
from ipalm.ingest.uploader import Outcome, PreparedDocument, rejected_locally


@dataclass
class Prepared:
    """Documents ready to send, and the inputs that could not be prepared (with reasons)."""

    documents: list[PreparedDocument] = field(default_factory=list)
    refused: list[Outcome] = field(default_factory=list)


def write_bundle(doc: PreparedDocument, out_dir: Path) -> Path:
    """Write one formatted document as a bundle file in ``out_dir``; return its path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", doc.source).strip("_") or doc.upload_id
    path = out_dir / f"upload_{name}.json"
    files = {key: os.path.relpath(p.resolve(), out_dir.resolve()) for key, p in doc.files.items()}
    bundle = {
        "ipalm_upload": BUNDLE_VERSION,
        "source": doc.source,
        "document": doc.document,
        "files": files,
        "notes": list(doc.notes),
    }
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(bundle, indent=1, sort_keys=True), "utf-8")
    tmp.replace(path)
    return path


def read_bundle(path: Path, data: dict[str, Any]) -> PreparedDocument:
    """A bundle file as a prepared document (its files must still exist)."""
    files: dict[str, Path] = {}
    problems: list[FieldError] = []
    for key, relative in dict(data.get("files") or {}).items():
        local = (path.parent / str(relative)).resolve()
        if not local.is_file():
            problems.append(FieldError(f"files.{key}", f"{relative} does not exist any more"))
        files[str(key)] = local
    document = data.get("document")
    if not isinstance(document, dict) or "upload_id" not in document:
        problems.append(FieldError("document", "a bundle needs a document with an upload_id"))
    if problems:
        raise DocumentError(problems)
    assert isinstance(document, dict)
    return PreparedDocument(
        document, files, str(data.get("source") or path.name), tuple(data.get("notes") or ())
    )


def prepare(paths: Iterable[Path], *, skip_invalid_estimates: bool = False) -> Prepared:
    """Turn every input into documents; inputs that fail are refused, the others go on."""
    prepared = Prepared()
    folders: list[Path] = []
    files: list[Path] = []
    for path in paths:
        if path.is_dir() and not experiment_folders([path]):
            # A folder of formatted documents or 2022 upload files.
            found = sorted(path.glob("upload_*.json"))
            if not found:
                prepared.refused.append(
                    rejected_locally(
                        str(path),
                        "no experiment folder (setup.json, experiment_*) and no upload_*.json here",
                    )
                )
            files += found
        elif path.is_dir():
            folders.append(path)
        else:
            files.append(path)
    listings: dict[Path, FolderListing] = {}  # each folder listed once for its documents
    for path in files:
        try:
            if not path.is_file():
                raise DocumentError([FieldError("", f"{path} does not exist")])
            data = load_legacy_json(path)
            if "ipalm_upload" in data:
                prepared.documents.append(read_bundle(path, data))
            else:
                folder = path.parent.resolve()
                if folder not in listings:
                    listings[folder] = list_folder(path.parent)
                conversion = convert_legacy(
                    data,
                    find_files_beside(path, listings[folder]),
                    skip_invalid_estimates=skip_invalid_estimates,
                )
                prepared.documents.append(
                    PreparedDocument(
                        conversion.document,
                        dict(conversion.files),
                        str(path),
                        tuple(conversion.notes) + tuple(f"skipped {e}" for e in conversion.skipped),
                    )
                )
        except DocumentError as exc:
            prepared.refused.append(rejected_locally(str(path), exc.errors))
    report = format_experiments(folders, skip_invalid_estimates=skip_invalid_estimates)
    prepared.documents += report.documents
    prepared.refused += [rejected_locally(source, errors) for source, errors in report.problems]
    return prepared
