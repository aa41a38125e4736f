-- Version 10: each attempt counter records when it expires (its last attempt plus its limiter's
-- window), so that counting an attempt also deletes expired counters and the table stays as
-- small as the recent attempts. Counters stored before have no window on record: they expire
-- at once (an upgrade forgets them, as a restart of a limiter in memory would).
ALTER TABLE attempts ADD COLUMN expires TEXT NOT NULL DEFAULT '';
UPDATE attempts SET expires = last;
CREATE INDEX attempts_expires ON attempts(expires);
