-- Version 2: accounts can be deactivated (their tokens stop working), tokens are listed per user.

ALTER TABLE users ADD COLUMN active INTEGER NOT NULL DEFAULT 1 CHECK (active IN (0, 1));
CREATE INDEX api_tokens_user ON api_tokens(user_id);
