-- Version 9: a same-object link records the user who made it (who may remove it again with
-- the link's objects' owners and the admins); links stored before have no creator.
ALTER TABLE same_object ADD COLUMN created_by TEXT REFERENCES users(id);
