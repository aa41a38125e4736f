"""The uploader: send prepared documents to an ipalm server, with a ledger, retries and a summary.

Every document carries an upload id derived from its content, so a retry, a second run or a
run after a crash never stores anything twice: the server answers a known id with the stored
measurement (``already present``). A local ledger (JSON lines) remembers what each server
accepted, so a second run does not even send it. Only the server's acceptance marks a
document as uploaded; a rejection is reported with the server's reasons.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

from ipalm.client import RETRYABLE_STATUSES, is_retryable
from ipalm.graph.errors import FieldError

DEFAULT_SERVER = "http://127.0.0.1:8000"
#: Sent with every multipart request: the server refuses one without a non-simple header, which
#: a cross-site form cannot send (its protection against request forgery).
MULTIPART_HEADERS = {"GraphQL-Require-Preflight": "1"}
BATCH_MUTATION = """
mutation Upload($uploads: [UploadInput!]!) {
  uploadMeasurements(uploads: $uploads) {
    index accepted created uploadId warnings errors { path message } measurementId
  }
}
"""


@dataclass(frozen=True)
class PreparedDocument:
    """A native upload document ready to send, with the local files it refers to."""

    document: dict[str, Any]
    files: dict[str, Path]
    source: str
    notes: tuple[str, ...] = ()

    @property
    def upload_id(self) -> str:
        """The document's upload id."""
        return str(self.document["upload_id"])


@dataclass(frozen=True)
class Outcome:
    """What happened to one document."""

    source: str
    upload_id: str | None
    status: str  # "accepted", "present", "rejected", "failed"
    measurement_id: str | None = None
    reasons: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()


@dataclass
class UploadSummary:
    """The outcome of every document of a run."""

    outcomes: list[Outcome] = field(default_factory=list)

    def count(self, status: str) -> int:
        """How many documents ended with ``status``."""
        return sum(1 for o in self.outcomes if o.status == status)

    @property
    def ok(self) -> bool:
        """True when nothing was rejected and nothing failed."""
        return self.count("rejected") == 0 and self.count("failed") == 0

    def lines(self) -> list[str]:
        """A human summary: the counts, then each rejection or failure with its reasons."""
        lines = [
            f"accepted {self.count('accepted')}, already present {self.count('present')},"
            f" rejected {self.count('rejected')}, failed {self.count('failed')}"
        ]
        for o in self.outcomes:
            if o.status in ("rejected", "failed"):
                lines.append(f"{o.status}: {o.source}")
                lines += [f"  {reason}" for reason in o.reasons]
        return lines


class Ledger:
    """A JSON-lines record of the upload ids each server accepted from each account.

    An upload id is unique per owner on the server, so an entry counts only for the account
    (``account_key`` of the token) that uploaded it; entries without an account (written by
    older versions) count for none, and their documents are sent again, which the server
    answers with the stored measurement when it is the same owner's.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._accepted: dict[tuple[str, str, str], str] = {}
        if path.exists():
            for line in path.read_text("utf-8").splitlines():
                if not line.strip():
                    continue
                try:
                    entry = json.loads(line)
                    key = (entry["server"], entry.get("account", ""), entry["upload_id"])
                    self._accepted[key] = entry["measurement"]
                except (ValueError, KeyError, TypeError, AttributeError):
                    # A line cut short by a crash: the document is simply sent again.
                    continue

    def measurement(self, server: str, upload_id: str, account: str = "") -> str | None:
        """The measurement a server stored for an account's upload id, if recorded."""
        if not account:
            return None
        return self._accepted.get((server, account, upload_id))

    def record(self, server: str, upload_id: str, measurement_id: str, account: str = "") -> None:
        """Append an accepted upload (flushed to disk at once)."""
        self._accepted[(server, account, upload_id)] = measurement_id
        self.path.parent.mkdir(parents=True, exist_ok=True)
        entry = {"server": server, "upload_id": upload_id, "measurement": measurement_id}
        if account:
            entry["account"] = account
        with self.path.open("a", encoding="utf-8") as f:
            f.write(json.dumps(entry) + "\n")
            f.flush()
            os.fsync(f.fileno())


def account_key(token: str | None) -> str:
    """The ledger's name for the account of a token: a short digest (never the token), or ""
    without a token."""
    if not token:
        return ""
    return "sha256:" + hashlib.sha256(token.encode("utf-8")).hexdigest()[:16]


class UploadFailed(Exception):
    """The server could not be reached or kept failing (after the retries)."""


class Uploader:
    """Send documents in batches over HTTP, with a ledger and bounded retries."""

    def __init__(
        self,
        server: str | None = None,
        token: str | None = None,
        ledger: Path | None = None,
        batch_size: int = 20,
        retries: int = 5,
        backoff: float = 0.5,
        timeout: float = 120.0,
        client: httpx.Client | None = None,
    ) -> None:
        self.server = (server or os.environ.get("IPALM_SERVER") or DEFAULT_SERVER).rstrip("/")
        self.token = token if token is not None else os.environ.get("IPALM_TOKEN")
        self.ledger = Ledger(ledger or Path(".ipalm") / "uploaded.jsonl")
        self.account = account_key(self.token)
        self.batch_size = batch_size
        self.retries = retries
        self.backoff = backoff
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        self.client = client or httpx.Client(
            base_url=self.server, headers=headers, timeout=timeout
        )  # TLS verification stays on

    def close(self) -> None:
        """Close the HTTP client."""
        self.client.close()

    def __enter__(self) -> Uploader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def upload(
        self, documents: Iterable[PreparedDocument], progress: Callable[[int], None] | None = None
    ) -> UploadSummary:
        """Upload every document; return what happened to each (never raises for a document).

        ``progress`` is called with the number of documents finished after each batch.
        """
        summary = UploadSummary()
        pending: list[PreparedDocument] = []
        for doc in documents:
            known = self.ledger.measurement(self.server, doc.upload_id, self.account)
            if known is not None:
                summary.outcomes.append(
                    Outcome(doc.source, doc.upload_id, "present", known, notes=doc.notes)
                )
                if progress:
                    progress(1)
                continue
            pending.append(doc)
        for batch in _batches(pending, self.batch_size):
            outcomes = self._send_batch(batch)
            summary.outcomes += outcomes
            if progress:
                progress(len(batch))
        return summary

    def _send_batch(self, batch: Sequence[PreparedDocument]) -> list[Outcome]:
        try:
            results = self._post_with_retries(batch)
        except UploadFailed as exc:
            return [
                Outcome(d.source, d.upload_id, "failed", reasons=(str(exc),), notes=d.notes)
                for d in batch
            ]
        outcomes = []
        for doc, result in zip(batch, results, strict=True):
            if result["accepted"]:
                mid = result["measurementId"]
                self.ledger.record(self.server, doc.upload_id, mid, self.account)
                status = "accepted" if result["created"] else "present"
                outcomes.append(
                    Outcome(
                        doc.source, doc.upload_id, status, mid, tuple(result["warnings"]), doc.notes
                    )
                )
            else:
                reasons = tuple(
                    f"{e['path']}: {e['message']}" if e["path"] else e["message"]
                    for e in result["errors"]
                )
                outcomes.append(
                    Outcome(doc.source, doc.upload_id, "rejected", None, reasons, doc.notes)
                )
        return outcomes

    def _post_with_retries(self, batch: Sequence[PreparedDocument]) -> list[dict[str, Any]]:
        last = "no attempt"
        for attempt in range(self.retries):
            if attempt:
                time.sleep(self.backoff * 2 ** (attempt - 1))
            try:
                response = self._post(batch)
            except httpx.TransportError as exc:
                last = f"{type(exc).__name__}: {exc}"
                continue
            if response.status_code in RETRYABLE_STATUSES:
                last = f"HTTP {response.status_code}"
                continue
            try:
                body = response.json()
            except ValueError:
                raise UploadFailed(f"HTTP {response.status_code}: not a JSON answer") from None
            if body.get("errors"):
                messages = "; ".join(e.get("message", "?") for e in body["errors"])
                codes = {e.get("extensions", {}).get("code") for e in body["errors"]}
                if is_retryable(response.status_code, codes):
                    last = messages
                    continue
                raise UploadFailed(f"the server refused the request: {messages}")
            results: list[dict[str, Any]] = body["data"]["uploadMeasurements"]
            return results
        raise UploadFailed(f"gave up after {self.retries} attempts: {last}")

    def _post(self, batch: Sequence[PreparedDocument]) -> httpx.Response:
        uploads: list[dict[str, Any]] = []
        mapping: dict[str, list[str]] = {}
        parts: list[tuple[str, tuple[str, bytes, str]]] = []
        for i, doc in enumerate(batch):
            files = []
            for j, (name, path) in enumerate(sorted(doc.files.items())):
                files.append({"name": name, "file": None})
                key = str(len(parts))
                mapping[key] = [f"variables.uploads.{i}.files.{j}.file"]
                parts.append((key, (name, path.read_bytes(), "application/octet-stream")))
            uploads.append({"document": doc.document, "files": files})
        operations = json.dumps({"query": BATCH_MUTATION, "variables": {"uploads": uploads}})
        if not parts:
            return self.client.post(
                "/graphql", content=operations, headers={"Content-Type": "application/json"}
            )
        return self.client.post(
            "/graphql",
            data={"operations": operations, "map": json.dumps(mapping)},
            files=parts,
            headers=MULTIPART_HEADERS,
        )


def _batches(items: Sequence[PreparedDocument], size: int) -> Iterator[list[PreparedDocument]]:
    for start in range(0, len(items), size):
        yield list(items[start : start + size])


def rejected_locally(source: str, errors: Sequence[FieldError] | str) -> Outcome:
    """The outcome of a document that could not even be prepared (a broken folder, say)."""
    reasons = (
        (errors,)
        if isinstance(errors, str)
        else tuple(f"{e.path}: {e.message}" if e.path else e.message for e in errors)
    )
    return Outcome(source, None, "rejected", reasons=reasons)
