"""The domain model and the store: one interface (``GraphStore``), two backends, a file store.

Open a store with ``open_store(url)`` (``sqlite:///path.db``, ``neo4j://...`` or ``bolt://...``)
and call ``setup()`` once; write documents with ``write_measurement`` and read them back with
``get_measurement`` and ``list_measurements``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ipalm.graph.documents import MeasurementDocument, parse_measurement_document
    from ipalm.graph.errors import (
        Conflict,
        DocumentError,
        FieldError,
        IpalmError,
        NotFound,
        PayloadTooLarge,
        StoreUnavailable,
    )
    from ipalm.graph.files import FileStore
    from ipalm.graph.model import MeasurementFilter, MeasurementRecord, Page, WriteResult
    from ipalm.graph.registry import open_store, register_store
    from ipalm.graph.store import GraphStore, UploadItem

#: Where each name of the package's interface lives: imported on first use, so that importing
#: one light submodule (``ipalm.graph.errors``) does not load the store, pint and pydantic.
_HOMES = {
    "MeasurementDocument": "documents",
    "parse_measurement_document": "documents",
    "Conflict": "errors",
    "DocumentError": "errors",
    "FieldError": "errors",
    "IpalmError": "errors",
    "NotFound": "errors",
    "PayloadTooLarge": "errors",
    "StoreUnavailable": "errors",
    "FileStore": "files",
    "MeasurementFilter": "model",
    "MeasurementRecord": "model",
    "Page": "model",
    "WriteResult": "model",
    "open_store": "registry",
    "register_store": "registry",
    "GraphStore": "store",
    "UploadItem": "store",
}


def __getattr__(name: str) -> Any:
    """A name of the package's interface, from its submodule."""
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{home}"), name)


__all__ = [
    "Conflict",
    "DocumentError",
    "FieldError",
    "FileStore",
    "GraphStore",
    "IpalmError",
    "MeasurementDocument",
    "MeasurementFilter",
    "MeasurementRecord",
    "NotFound",
    "Page",
    "PayloadTooLarge",
    "StoreUnavailable",
    "UploadItem",
    "WriteResult",
    "open_store",
    "parse_measurement_document",
    "register_store",
]
