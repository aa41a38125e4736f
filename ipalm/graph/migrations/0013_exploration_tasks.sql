-- Version 13: a benchmark task may be of kind 'exploration' (the policies of the exploration
-- loop, scored by bench/explore.py: ipalm.benchmark.exploration). SQLite cannot change a CHECK,
-- so the table is rebuilt with foreign keys off (the submissions that name a task keep it) and
-- they are checked before commit.
-- ipalm: foreign_keys=off
CREATE TABLE benchmark_tasks_v13 (
    name TEXT PRIMARY KEY,
    property TEXT NOT NULL,
    kind TEXT NOT NULL CHECK (kind IN ('continuous', 'categorical', 'exploration')),
    body TEXT NOT NULL,
    created TEXT NOT NULL
);
INSERT INTO benchmark_tasks_v13 SELECT name, property, kind, body, created FROM benchmark_tasks;
DROP TABLE benchmark_tasks;
ALTER TABLE benchmark_tasks_v13 RENAME TO benchmark_tasks;
