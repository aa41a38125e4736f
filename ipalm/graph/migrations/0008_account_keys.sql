-- Version 8: usernames and emails are unique case-insensitively, and attempts (failed logins,
-- registrations) are counted in the store, shared by every worker.
-- username_key / email_key hold the ASCII-lowercased name (``account_key``); a store that
-- already holds case-variants keeps them all: the oldest of each group gets the key, the later
-- ones keep NULL (they still sign in by their exact name), and no new variant can be added.
ALTER TABLE users ADD COLUMN username_key TEXT;
ALTER TABLE users ADD COLUMN email_key TEXT;
UPDATE users SET username_key = lower(username) WHERE id = (
    SELECT u.id FROM users u WHERE lower(u.username) = lower(users.username)
    ORDER BY u.created, u.id LIMIT 1
);
UPDATE users SET email_key = lower(email) WHERE id = (
    SELECT u.id FROM users u WHERE lower(u.email) = lower(users.email)
    ORDER BY u.created, u.id LIMIT 1
);
CREATE UNIQUE INDEX users_username_key ON users(username_key);
CREATE UNIQUE INDEX users_email_key ON users(email_key);
CREATE INDEX users_username_lower ON users(lower(username));
CREATE INDEX users_email_lower ON users(lower(email));

CREATE TABLE attempts (
    key TEXT PRIMARY KEY,
    count INTEGER NOT NULL,
    last TEXT NOT NULL
);
