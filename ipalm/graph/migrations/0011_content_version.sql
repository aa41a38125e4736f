-- Version 11: a counter every committed write transaction increments, whatever it wrote: the
-- token of the GraphQL response cache (ipalm/server/response_cache.py), which must see any
-- change to what a query can read, not only the priors' or the leaderboards' evidence.
CREATE TABLE IF NOT EXISTS content_version (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    n INTEGER NOT NULL
);
INSERT OR IGNORE INTO content_version VALUES (1, 0);
