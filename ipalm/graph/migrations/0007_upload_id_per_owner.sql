-- Version 7: an upload id is unique per owner, not across users (the same id from another user
-- is a different upload). SQLite cannot drop a column's UNIQUE, so the table is rebuilt; the
-- runner applies a script marked "foreign_keys=off" with foreign keys off (so dropping the old
-- table neither cascades to nor nulls the rows that refer to it) and checks them before commit.
-- ipalm: foreign_keys=off
CREATE TABLE measurements_v7 (
    id TEXT PRIMARY KEY,
    upload_id TEXT NOT NULL,
    object_id TEXT NOT NULL REFERENCES object_instances(id),
    setup_id TEXT NOT NULL REFERENCES setups(id),
    owner_id TEXT NOT NULL REFERENCES users(id),
    created TEXT NOT NULL,
    measured_at TEXT,
    ground_truth INTEGER NOT NULL CHECK (ground_truth IN (0, 1)),
    method TEXT,
    image_sha TEXT REFERENCES files(sha256),
    image_name TEXT,
    UNIQUE (owner_id, upload_id)
);
INSERT INTO measurements_v7
    SELECT id, upload_id, object_id, setup_id, owner_id, created, measured_at, ground_truth,
           method, image_sha, image_name
    FROM measurements;
DROP TABLE measurements;
ALTER TABLE measurements_v7 RENAME TO measurements;
CREATE INDEX measurements_created ON measurements(created, id);
CREATE INDEX measurements_object ON measurements(object_id);
CREATE INDEX measurements_setup ON measurements(setup_id);
CREATE INDEX measurements_owner ON measurements(owner_id);
