"""Take a SQLite store file back to an earlier schema version, for the migration tests.

Each later migration is undone by dropping the tables it created and putting back a
placeholder under each name it dropped (the migrations drop the version-1 placeholders before
creating their tables), then forgetting its ``schema_version`` row. The store's data in the
other tables stays, as it would in a file written by an older ipalm.
"""

from __future__ import annotations

import sqlite3
from importlib import resources
from pathlib import Path

#: Per migration: the tables it creates, and the placeholders it drops.
UNDO: dict[int, tuple[tuple[str, ...], tuple[str, ...]]] = {
    3: (
        ("prior_continuous", "prior_labels", "reference_tables", "priors_version"),
        ("priors", "beliefs"),
    ),
    4: (("grasp_proposals",), ("grasp_proposals",)),
    5: (("scores", "submissions", "benchmark_tasks"), ("scores", "submissions", "benchmark_tasks")),
    6: (("benchmark_version",), ()),
    7: ((), ()),
    8: (("attempts",), ()),
    9: ((), ()),
    10: ((), ()),
    11: (("content_version",), ()),
    12: (("grippers",), ()),
    13: ((), ()),
}

#: Per migration that changed a table in place: the SQL that puts the old table back.
UNDO_SQL: dict[int, str] = {
    7: """
CREATE TABLE measurements_v6 (
    id TEXT PRIMARY KEY,
    upload_id TEXT NOT NULL UNIQUE,
    object_id TEXT NOT NULL REFERENCES object_instances(id),
    setup_id TEXT NOT NULL REFERENCES setups(id),
    owner_id TEXT NOT NULL REFERENCES users(id),
    created TEXT NOT NULL,
    measured_at TEXT,
    ground_truth INTEGER NOT NULL CHECK (ground_truth IN (0, 1)),
    method TEXT,
    image_sha TEXT REFERENCES files(sha256),
    image_name TEXT
);
INSERT INTO measurements_v6 SELECT * FROM measurements;
DROP TABLE measurements;
ALTER TABLE measurements_v6 RENAME TO measurements;
CREATE INDEX measurements_created ON measurements(created, id);
CREATE INDEX measurements_object ON measurements(object_id);
CREATE INDEX measurements_setup ON measurements(setup_id);
CREATE INDEX measurements_owner ON measurements(owner_id);
""",
    8: """
DROP INDEX users_username_key;
DROP INDEX users_email_key;
DROP INDEX users_username_lower;
DROP INDEX users_email_lower;
ALTER TABLE users DROP COLUMN username_key;
ALTER TABLE users DROP COLUMN email_key;
""",
    9: """
CREATE TABLE same_object_v8 (
    a TEXT NOT NULL REFERENCES object_instances(id) ON DELETE CASCADE,
    b TEXT NOT NULL REFERENCES object_instances(id) ON DELETE CASCADE,
    created TEXT NOT NULL,
    PRIMARY KEY (a, b),
    CHECK (a < b)
);
INSERT INTO same_object_v8 SELECT a, b, created FROM same_object;
DROP TABLE same_object;
ALTER TABLE same_object_v8 RENAME TO same_object;
CREATE INDEX same_object_b ON same_object(b);
""",
    10: """
DROP INDEX attempts_expires;
ALTER TABLE attempts DROP COLUMN expires;
""",
    13: """
DELETE FROM scores WHERE submission_id IN (SELECT s.id FROM submissions s
    JOIN benchmark_tasks t ON t.name = s.task WHERE t.kind = 'exploration');
DELETE FROM submissions WHERE task IN (SELECT name FROM benchmark_tasks
    WHERE kind = 'exploration');
DELETE FROM benchmark_tasks WHERE kind = 'exploration';
CREATE TABLE benchmark_tasks_v12 (
    name TEXT PRIMARY KEY,
    property TEXT NOT NULL,
    kind TEXT NOT NULL CHECK (kind IN ('continuous', 'categorical')),
    body TEXT NOT NULL,
    created TEXT NOT NULL
);
INSERT INTO benchmark_tasks_v12 SELECT * FROM benchmark_tasks;
DROP TABLE benchmark_tasks;
ALTER TABLE benchmark_tasks_v12 RENAME TO benchmark_tasks;
""",
}


def downgrade(path: Path, version: int) -> None:
    """Undo every migration above ``version`` in the SQLite file at ``path``."""
    with sqlite3.connect(path) as conn:
        latest = conn.execute("SELECT max(version) FROM schema_version").fetchone()[0]
        applied = {v for (v,) in conn.execute("SELECT version FROM schema_version")}
        missing = [v for v in range(version + 1, latest + 1) if v in applied and v not in UNDO]
        if missing:
            raise ValueError(f"no undo step for migration(s) {missing}: add them to UNDO")
        conn.execute("PRAGMA foreign_keys = OFF")
        for v in range(latest, version, -1):
            if v not in applied:
                continue
            created, dropped = UNDO[v]
            if v in UNDO_SQL:
                conn.executescript(UNDO_SQL[v])
            for table in created:
                conn.execute(f"DROP TABLE {table}")
            for table in dropped:
                conn.execute(f"CREATE TABLE {table} (id TEXT PRIMARY KEY)")
            conn.execute("DELETE FROM schema_version WHERE version = ?", (v,))


def latest_version() -> int:
    """The number of the newest migration shipped with the package."""
    folder = resources.files("ipalm.graph").joinpath("migrations")
    return max(int(f.name.split("_", 1)[0]) for f in folder.iterdir() if f.name.endswith(".sql"))
