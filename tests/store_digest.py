"""A digest of everything a store holds: its graph content and its file store's directory."""

from __future__ import annotations

import hashlib

from ipalm.graph.store import GraphStore


def files_digest(store: GraphStore) -> str:
    """SHA-256 over every file under the file store's root: relative path and content."""
    h = hashlib.sha256()
    root = store.files.root
    if root.exists():
        for path in sorted(p for p in root.rglob("*") if p.is_file()):
            h.update(str(path.relative_to(root)).encode())
            h.update(b"\0")
            h.update(hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()


def store_digest(store: GraphStore) -> str:
    """The store's full content (every SQLite row, or every Neo4j node and relationship,
    canonical and sorted, see ``GraphStore.content``) and its files, as one SHA-256."""
    return hashlib.sha256(f"{store.digest()}:{files_digest(store)}".encode()).hexdigest()
