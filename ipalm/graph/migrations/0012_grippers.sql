-- Version 12: the gripper registry. One row per parallel-jaw gripper, by name: its spec as
-- canonical JSON (stroke, pads, finger depth, palm, forces, pad friction and the sources of the
-- values; ipalm.graph.grippers.GripperSpec), whether it ships with ipalm (then it has no owner
-- and only an admin changes it), its owner, and when it was created and last changed. The
-- built-in grippers are inserted by every setup (INSERT OR IGNORE), like the properties.
CREATE TABLE grippers (
    name TEXT PRIMARY KEY,
    spec TEXT NOT NULL,
    builtin INTEGER NOT NULL CHECK (builtin IN (0, 1)),
    owner_id TEXT REFERENCES users(id),
    created TEXT NOT NULL,
    updated TEXT NOT NULL,
    CHECK (builtin = 1 OR owner_id IS NOT NULL)
);
