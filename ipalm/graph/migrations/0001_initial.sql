-- ipalm SQLite schema, version 1: the graph of docs/store.md as tables.
-- Ids are opaque text; times are fixed-width ISO 8601 UTC text (text order is time order);
-- JSON columns hold canonical JSON text.

CREATE TABLE users (
    id TEXT PRIMARY KEY,
    username TEXT NOT NULL UNIQUE,
    email TEXT NOT NULL UNIQUE,
    organization TEXT NOT NULL,
    password_hash TEXT,
    is_admin INTEGER NOT NULL DEFAULT 0 CHECK (is_admin IN (0, 1)),
    created TEXT NOT NULL
);

CREATE TABLE api_tokens (
    id TEXT PRIMARY KEY,
    user_id TEXT NOT NULL REFERENCES users(id) ON DELETE CASCADE,
    token_hash TEXT NOT NULL UNIQUE,
    name TEXT,
    created TEXT NOT NULL,
    revoked TEXT
);

CREATE TABLE properties (
    name TEXT PRIMARY KEY,
    definition TEXT NOT NULL          -- PropertyDef as JSON
);

CREATE TABLE datasets (
    name TEXT PRIMARY KEY
);

CREATE TABLE categories (
    name TEXT PRIMARY KEY,
    introduced_by TEXT REFERENCES users(id),
    introduced_in TEXT,               -- the measurement whose upload named it first
    created TEXT NOT NULL
);

CREATE TABLE category_is_a (
    child TEXT NOT NULL REFERENCES categories(name),
    parent TEXT NOT NULL REFERENCES categories(name),
    PRIMARY KEY (child, parent)
);

CREATE TABLE materials (
    name TEXT PRIMARY KEY,
    parent TEXT REFERENCES materials(name),
    introduced_by TEXT REFERENCES users(id),
    introduced_in TEXT,
    created TEXT NOT NULL
);

CREATE TABLE label_aliases (
    kind TEXT NOT NULL CHECK (kind IN ('category', 'material')),
    alias TEXT NOT NULL,
    target TEXT NOT NULL,
    PRIMARY KEY (kind, alias)
);

CREATE TABLE files (
    sha256 TEXT PRIMARY KEY,
    size INTEGER NOT NULL,
    media_type TEXT,
    created TEXT NOT NULL
);

CREATE TABLE object_instances (
    id TEXT PRIMARY KEY,
    identity_key TEXT NOT NULL UNIQUE,
    dataset TEXT REFERENCES datasets(name),
    dataset_id TEXT,
    maker TEXT,
    common_name TEXT,
    category TEXT REFERENCES categories(name),
    other TEXT,
    file_sha TEXT REFERENCES files(sha256),
    file_name TEXT,
    owner_id TEXT REFERENCES users(id),
    created TEXT NOT NULL
);
CREATE INDEX object_instances_category ON object_instances(category);
CREATE INDEX object_instances_dataset ON object_instances(dataset);

CREATE TABLE same_object (
    a TEXT NOT NULL REFERENCES object_instances(id) ON DELETE CASCADE,
    b TEXT NOT NULL REFERENCES object_instances(id) ON DELETE CASCADE,
    created TEXT NOT NULL,
    PRIMARY KEY (a, b),
    CHECK (a < b)
);
CREATE INDEX same_object_b ON same_object(b);

CREATE TABLE setup_elements (
    id TEXT PRIMARY KEY,
    key TEXT NOT NULL UNIQUE,
    type TEXT NOT NULL,
    name TEXT NOT NULL,
    parameters TEXT,
    output_quantities TEXT NOT NULL DEFAULT '[]'
);
CREATE INDEX setup_elements_name ON setup_elements(name);

CREATE TABLE setups (
    id TEXT PRIMARY KEY,
    key TEXT NOT NULL UNIQUE,
    created TEXT NOT NULL
);

CREATE TABLE setup_members (
    setup_id TEXT NOT NULL REFERENCES setups(id),
    element_id TEXT NOT NULL REFERENCES setup_elements(id),
    PRIMARY KEY (setup_id, element_id)
);
CREATE INDEX setup_members_element ON setup_members(element_id);

CREATE TABLE algorithms (
    id TEXT PRIMARY KEY,
    key TEXT NOT NULL UNIQUE,
    repository TEXT NOT NULL,
    version TEXT
);

CREATE TABLE measurements (
    id TEXT PRIMARY KEY,
    upload_id TEXT NOT NULL UNIQUE,
    object_id TEXT NOT NULL REFERENCES object_instances(id),
    setup_id TEXT NOT NULL REFERENCES setups(id),
    owner_id TEXT NOT NULL REFERENCES users(id),
    created TEXT NOT NULL,
    measured_at TEXT,
    ground_truth INTEGER NOT NULL CHECK (ground_truth IN (0, 1)),
    method TEXT,
    image_sha TEXT REFERENCES files(sha256),
    image_name TEXT
);
CREATE INDEX measurements_created ON measurements(created, id);
CREATE INDEX measurements_object ON measurements(object_id);
CREATE INDEX measurements_setup ON measurements(setup_id);
CREATE INDEX measurements_owner ON measurements(owner_id);

CREATE TABLE poses (
    measurement_id TEXT NOT NULL REFERENCES measurements(id) ON DELETE CASCADE,
    kind TEXT NOT NULL CHECK (kind IN ('object', 'gripper')),
    tx REAL NOT NULL, ty REAL NOT NULL, tz REAL NOT NULL,
    qx REAL NOT NULL, qy REAL NOT NULL, qz REAL NOT NULL, qw REAL NOT NULL,
    grasped INTEGER,
    PRIMARY KEY (measurement_id, kind)
);

CREATE TABLE grasps (
    measurement_id TEXT PRIMARY KEY REFERENCES measurements(id) ON DELETE CASCADE,
    tx REAL NOT NULL, ty REAL NOT NULL, tz REAL NOT NULL,
    qx REAL NOT NULL, qy REAL NOT NULL, qz REAL NOT NULL, qw REAL NOT NULL,
    grasped INTEGER,
    closing_speed REAL,
    max_effort REAL,
    effort_unit TEXT
);

CREATE TABLE sensor_outputs (
    id TEXT PRIMARY KEY,
    measurement_id TEXT NOT NULL REFERENCES measurements(id) ON DELETE CASCADE,
    position INTEGER NOT NULL,
    element_id TEXT NOT NULL REFERENCES setup_elements(id),
    quantity TEXT NOT NULL,
    unit TEXT,
    sample_count INTEGER,
    samples BLOB,                     -- little-endian float64, sample_count of them
    file_sha TEXT REFERENCES files(sha256),
    file_name TEXT,
    parameters TEXT,
    CHECK ((samples IS NULL) <> (file_sha IS NULL))
);
CREATE INDEX sensor_outputs_measurement ON sensor_outputs(measurement_id, position);

CREATE TABLE estimates (
    id TEXT PRIMARY KEY,
    measurement_id TEXT NOT NULL REFERENCES measurements(id) ON DELETE CASCADE,
    position INTEGER NOT NULL,
    property TEXT NOT NULL REFERENCES properties(name),
    kind TEXT NOT NULL CHECK (kind IN ('continuous', 'categorical')),
    method TEXT,
    ground_truth INTEGER NOT NULL CHECK (ground_truth IN (0, 1)),
    algorithm_id TEXT REFERENCES algorithms(id),
    other TEXT
);
CREATE INDEX estimates_measurement ON estimates(measurement_id, position);
CREATE INDEX estimates_property ON estimates(property);

CREATE TABLE estimate_elements (
    estimate_id TEXT NOT NULL REFERENCES estimates(id) ON DELETE CASCADE,
    position INTEGER NOT NULL,
    name TEXT NOT NULL,
    mean REAL NOT NULL,
    std REAL CHECK (std IS NULL OR std >= 0),
    unit TEXT NOT NULL,
    input_unit TEXT,
    other TEXT,
    file_sha TEXT REFERENCES files(sha256),
    file_name TEXT,
    PRIMARY KEY (estimate_id, position)
);

CREATE TABLE estimate_probabilities (
    estimate_id TEXT NOT NULL REFERENCES estimates(id) ON DELETE CASCADE,
    position INTEGER NOT NULL,
    label_kind TEXT NOT NULL CHECK (label_kind IN ('category', 'material')),
    label TEXT NOT NULL,
    p REAL NOT NULL CHECK (p >= 0 AND p <= 1),
    PRIMARY KEY (estimate_id, position)
);
CREATE INDEX estimate_probabilities_label ON estimate_probabilities(label_kind, label);

-- Computed by the priors, grasping and benchmark issues; the tables exist from the start.

CREATE TABLE priors (
    category TEXT NOT NULL REFERENCES categories(name),
    property TEXT NOT NULL REFERENCES properties(name),
    family TEXT NOT NULL,
    parameters TEXT NOT NULL,
    statistics TEXT NOT NULL,
    instance_count INTEGER NOT NULL,
    measurement_count INTEGER NOT NULL,
    sources TEXT NOT NULL,
    updated TEXT NOT NULL,
    PRIMARY KEY (category, property)
);

CREATE TABLE beliefs (
    object_id TEXT NOT NULL REFERENCES object_instances(id) ON DELETE CASCADE,
    property TEXT NOT NULL REFERENCES properties(name),
    family TEXT NOT NULL,
    parameters TEXT NOT NULL,
    statistics TEXT NOT NULL,
    measurement_count INTEGER NOT NULL,
    sources TEXT NOT NULL,
    updated TEXT NOT NULL,
    PRIMARY KEY (object_id, property)
);

CREATE TABLE grasp_proposals (
    id TEXT PRIMARY KEY,
    object_id TEXT NOT NULL REFERENCES object_instances(id) ON DELETE CASCADE,
    gripper TEXT NOT NULL,
    tx REAL NOT NULL, ty REAL NOT NULL, tz REAL NOT NULL,
    qx REAL NOT NULL, qy REAL NOT NULL, qz REAL NOT NULL, qw REAL NOT NULL,
    width REAL NOT NULL,
    score REAL NOT NULL,
    algorithm_id TEXT REFERENCES algorithms(id),
    outcome INTEGER,
    measurement_id TEXT REFERENCES measurements(id) ON DELETE SET NULL,
    created TEXT NOT NULL
);
CREATE INDEX grasp_proposals_object ON grasp_proposals(object_id, gripper);

CREATE TABLE benchmark_tasks (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL UNIQUE,
    property TEXT NOT NULL REFERENCES properties(name),
    modality TEXT,
    ground_truth_source TEXT NOT NULL,
    object_ids TEXT NOT NULL,
    description TEXT NOT NULL DEFAULT ''
);

CREATE TABLE submissions (
    id TEXT PRIMARY KEY,
    task_id TEXT NOT NULL REFERENCES benchmark_tasks(id) ON DELETE CASCADE,
    owner_id TEXT NOT NULL REFERENCES users(id),
    setup_id TEXT REFERENCES setups(id),
    algorithm_id TEXT REFERENCES algorithms(id),
    created TEXT NOT NULL,
    payload TEXT NOT NULL
);

CREATE TABLE scores (
    submission_id TEXT NOT NULL REFERENCES submissions(id) ON DELETE CASCADE,
    metric TEXT NOT NULL,
    value REAL NOT NULL,
    ci_low REAL,
    ci_high REAL,
    PRIMARY KEY (submission_id, metric)
);
