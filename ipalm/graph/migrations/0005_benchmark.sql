-- Version 5: the benchmark. A task keeps its whole definition (objects with their ground truth,
-- unit, element) as JSON, fixed once stored; a submission keeps its accepted estimates (JSON),
-- its rejected rows with their line numbers, who and what made it (the setup by name, linked
-- to the graph's Setup when known; the algorithm by URL and version; the input modality) and
-- whether it is a baseline; its score holds every metric (JSON). The placeholder tables of
-- version 1 were never written.

DROP TABLE scores;
DROP TABLE submissions;
DROP TABLE benchmark_tasks;

CREATE TABLE benchmark_tasks (
    name TEXT PRIMARY KEY,
    property TEXT NOT NULL,
    kind TEXT NOT NULL CHECK (kind IN ('continuous', 'categorical')),
    body TEXT NOT NULL,
    created TEXT NOT NULL
);

CREATE TABLE submissions (
    id TEXT PRIMARY KEY,
    key TEXT NOT NULL UNIQUE,
    task TEXT NOT NULL REFERENCES benchmark_tasks(name),
    setup TEXT NOT NULL,
    setup_id TEXT REFERENCES setups(id) ON DELETE SET NULL,
    algorithm TEXT NOT NULL,
    version TEXT,
    modality TEXT NOT NULL,
    baseline INTEGER NOT NULL CHECK (baseline IN (0, 1)),
    source TEXT NOT NULL,
    owner_id TEXT REFERENCES users(id),
    rejected TEXT NOT NULL,
    estimates TEXT NOT NULL,
    created TEXT NOT NULL
);
-- A leaderboard: one task's submissions (of one modality), oldest first.
CREATE INDEX submissions_task ON submissions(task, modality, created, id);

CREATE TABLE scores (
    submission_id TEXT PRIMARY KEY REFERENCES submissions(id) ON DELETE CASCADE,
    metrics TEXT NOT NULL,
    scored TEXT NOT NULL
);
