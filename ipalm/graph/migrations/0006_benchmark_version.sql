-- Version 6: a counter bumped by every write that changes a leaderboard (a new benchmark task,
-- a new submission): the token of the cache of leaderboards (ipalm/benchmark/cache.py), as
-- priors_version is of the priors' cache.
CREATE TABLE IF NOT EXISTS benchmark_version (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    n INTEGER NOT NULL
);
INSERT OR IGNORE INTO benchmark_version VALUES (1, 0);
