"""Converting between Neo4j rows and records, and the Cypher fragments that read them."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

from ipalm.graph.evidence import ContinuousStat, LabelStat
from ipalm.graph.model import (
    AlgorithmRecord,
    EstimateElementRecord,
    EstimateRecord,
    FileRecord,
    GraspOutcome,
    GraspProposalRecord,
    GraspRecord,
    LabelProbabilityRecord,
    MeasurementRecord,
    ObjectInstanceRecord,
    PoseRecord,
    SensorOutputRecord,
    SetupElementRecord,
    SetupRecord,
    UserRecord,
)
from ipalm.graph.normalize import loads_or_none
from ipalm.graph.paging import encode_cursor
from ipalm.graph.timestamps import parse_time, read_stored_time


def file_record(data: Mapping[str, Any] | None, name: str | None = None) -> FileRecord | None:
    """The file of a File node's properties (``name`` overrides its own), None without one."""
    if not data or data.get("sha256") is None:
        return None
    return FileRecord(
        data["sha256"],
        int(data.get("size") or 0),
        data.get("media_type"),
        name if name is not None else data.get("name"),
    )


def file_param(record: FileRecord) -> dict[str, Any]:
    """A file as the parameters of its File node."""
    return {"sha256": record.sha256, "size": record.size, "media_type": record.media_type}


def object_record(
    o: Mapping[str, Any],
    category: str | None,
    file: Mapping[str, Any] | None,
    owner: str | None = None,
) -> ObjectInstanceRecord:
    """The object instance of an ObjectInstance node's properties, category, file and owner."""
    return ObjectInstanceRecord(
        o["id"],
        o.get("dataset"),
        o.get("dataset_id"),
        o.get("maker"),
        o.get("common_name"),
        category,
        loads_or_none(o.get("other")),
        file_record(file, o.get("file_name")),
        parse_time(o["created"]),
        owner,
    )


def user_record(u: Mapping[str, Any]) -> UserRecord:
    """The user of a User node's properties."""
    return UserRecord(
        u["id"],
        u["username"],
        u["email"],
        u["organization"],
        bool(u.get("is_admin")),
        parse_time(u["created"]),
        u.get("password_hash"),
        bool(u.get("active", True)),
    )


def setup_record(
    setup_id: str, elements: Sequence[Mapping[str, Any]], created: str | None
) -> SetupRecord:
    """The setup of a Setup node's id, its elements' properties and its creation time."""
    ordered = sorted(elements, key=lambda e: (e["type"], e["name"], e["id"]))
    return SetupRecord(
        setup_id,
        tuple(
            SetupElementRecord(
                e["id"],
                e["type"],
                e["name"],
                loads_or_none(e.get("parameters")),
                tuple(e.get("output_quantities") or ()),
            )
            for e in ordered
        ),
        parse_time(created) if created else None,
    )


#: A Setup ``s`` as one map (its id, creation time and elements' properties): read by
#: ``setup_records``.
SETUP = (
    "{id: s.id, created: s.created,"
    " elements: COLLECT { MATCH (s)-[:HAS]->(e:SetupElement) RETURN e {.*} }}"
)

#: Setups by id (``$ids``): a row per setup found, its ``SETUP`` map as ``s``.
READ_SETUPS = "UNWIND $ids AS i MATCH (s:Setup {id: i}) RETURN " + SETUP + " AS s"


def setup_records(setups: Sequence[Mapping[str, Any]]) -> dict[str, SetupRecord]:
    """The setups of ``SETUP`` maps, by id."""
    return {s["id"]: setup_record(s["id"], s["elements"], s["created"]) for s in setups}


#: Binds ``o`` to each instance of ``$category`` or of a category below it, once: from the
#: category down, rather than from every instance up.
IN_CATEGORY = (
    "MATCH (:Category {name: $category})<-[:IS_A*0..]-(k:Category)"
    " WITH DISTINCT k MATCH (k)<-[:INSTANCE_OF]-(o:ObjectInstance) WITH DISTINCT o"
)


#: Continues a query that has bound ``o``, an ObjectInstance, with its category, file and owner.
OBJECT_PARTS = (
    " OPTIONAL MATCH (o)-[:INSTANCE_OF]->(c:Category) OPTIONAL MATCH (o)-[:STORED_IN]->(f:File)"
    " OPTIONAL MATCH (ou:User {id: o.owner_id})"
)


OBJECT_RETURN = (
    OBJECT_PARTS + " RETURN o {.*} AS o, c.name AS category, f {.*} AS file, ou.username AS owner"
)


#: Ends a ``Neo4jStore._keyset`` query that has collected the page's ``rows``.
PAGE_RETURN = (
    " RETURN total, more, [n IN page | n.id] AS ids, [n IN page | n.created] AS created, rows"
)


def page_info(row: Mapping[str, Any]) -> tuple[int, str | None, bool]:
    """The total count, the end cursor and whether more follow, of a ``PAGE_RETURN`` row."""
    ids, created = row["ids"], row["created"]
    end = encode_cursor(created[-1], ids[-1]) if ids else None
    return int(row["total"]), end, bool(row["more"])


#: The statistics rows a transaction has locked and read: continuous and label rows by key.
Evidence = tuple[dict[str, ContinuousStat], dict[str, LabelStat]]


def vec3(values: Sequence[float]) -> tuple[float, float, float]:
    """A stored list as a 3-vector."""
    return (values[0], values[1], values[2])


def vec4(values: Sequence[float]) -> tuple[float, float, float, float]:
    """A stored list as a 4-vector (a quaternion)."""
    return (values[0], values[1], values[2], values[3])


def pose(m: Mapping[str, Any], kind: str) -> PoseRecord | None:
    """The ``kind`` pose (object, gripper, grasp) of a Measurement node, None if it has none."""
    t = m.get(f"{kind}_translation")
    if t is None:
        return None
    return PoseRecord(vec3(t), vec4(m[f"{kind}_rotation"]), m.get(f"{kind}_grasped"))


def grasp_record(r: Mapping[str, Any]) -> GraspProposalRecord:
    """The grasp proposal of a row of ``GRASP_RETURN``."""
    g = r["g"]
    a = r["a"]
    return GraspProposalRecord(
        id=g["id"],
        object_instance_id=r["object_id"],
        gripper=g["gripper"],
        pose=PoseRecord(vec3(g["translation"]), vec4(g["rotation"])),
        approach=vec3(g["approach"]),
        width=g["width"],
        score=g["score"],
        scores=json.loads(g["scores"]),
        algorithm=AlgorithmRecord(a["repository"], a.get("version")) if a else None,
        assumed_properties=json.loads(g["assumed_properties"]),
        outcome=GraspOutcome(
            bool(g["success"]), g.get("lifted_height"), g.get("reason"), parse_time(g["evaluated"])
        )
        if g.get("success") is not None
        else None,
        measurement_id=r["measurement_id"],
        owner=r["owner"],
        created=parse_time(g["created"]),
    )


def filled(record: ObjectInstanceRecord, fill: Mapping[str, Any]) -> ObjectInstanceRecord:
    """``record`` with the fields an upload filled in (category, names, file)."""

    return replace(record, **fill)


FILE_MERGE = (
    "MERGE (f:File {{sha256: {v}.sha256}}) ON CREATE SET f.size = {v}.size,"
    " f.media_type = {v}.media_type, f.created = $now"
)


LOOKUP = (
    "CALL () { UNWIND $uploads AS u MATCH (m:Measurement {owner_id: $owner, upload_id: u})"
    " RETURN collect({u: u, id: m.id}) AS existing }"
    " CALL () {"
    "  CALL () { UNWIND $keys AS k MATCH (o:ObjectInstance {identity_key: k}) RETURN o"
    "   UNION UNWIND $ids AS i MATCH (o:ObjectInstance {id: i}) RETURN o }"
    "  OPTIONAL MATCH (o)-[:INSTANCE_OF]->(c:Category) OPTIONAL MATCH (o)-[:STORED_IN]->(f:File)"
    "  OPTIONAL MATCH (ou:User {id: o.owner_id})"
    "  RETURN collect({o: o {.*}, category: c.name, file: f {.*}, owner: ou.username})"
    "  AS objects }"
    " RETURN existing, objects"
)


CATEGORY_MERGE = (
    "MERGE (c:Category {name: cat}) ON CREATE SET c.introduced_by = $owner,"
    " c.introduced_in = o.mid, c.created = $now CREATE (n)-[:INSTANCE_OF]->(c)"
)


CREATE_OBJECTS = (
    "UNWIND $objects AS o CREATE (n:ObjectInstance) SET n = o.props"
    " FOREACH (ds IN CASE WHEN o.dataset IS NULL THEN [] ELSE [o.dataset] END |"
    "   MERGE (d:Dataset {name: ds}) CREATE (n)-[:IN_DATASET {id: o.dataset_id}]->(d))"
    " FOREACH (cat IN CASE WHEN o.category IS NULL THEN [] ELSE [o.category] END | "
    + CATEGORY_MERGE
    + ")"
    " FOREACH (of IN CASE WHEN o.file IS NULL THEN [] ELSE [o.file] END | "
    + FILE_MERGE.format(v="of")
    + " CREATE (n)-[:STORED_IN]->(f))"
)


FILL_OBJECTS = (
    "UNWIND $fills AS o MATCH (n:ObjectInstance {id: o.id}) SET n += o.props"
    " FOREACH (ds IN CASE WHEN o.dataset IS NULL THEN [] ELSE [o.dataset] END |"
    "   MERGE (d:Dataset {name: ds}) MERGE (n)-[r:IN_DATASET]->(d) SET r.id = n.dataset_id)"
    " FOREACH (cat IN CASE WHEN o.category IS NULL THEN [] ELSE [o.category] END |"
    "   MERGE (c:Category {name: cat}) ON CREATE SET c.introduced_by = $owner,"
    "   c.created = $now MERGE (n)-[:INSTANCE_OF]->(c))"
)


LABEL_MERGE = (
    " CALL (n, es, x) {{ UNWIND es.{field} AS pr MERGE (l:{label} {{name: pr.label}})"
    " ON CREATE SET l.introduced_by = $owner, l.introduced_in = x.id, l.created = $now"
    " CREATE (n)-[:P {{p: pr.p, position: pr.position}}]->(l) }}"
)


CREATE_MEASUREMENTS = (
    "MATCH (u:User {id: $owner}) UNWIND $measurements AS m"
    " MATCH (o:ObjectInstance {id: m.object_id}) MATCH (s:Setup {key: m.setup_key})"
    " CREATE (x:Measurement) SET x = m.props, x.created = $now, x.owner_id = $owner"
    " CREATE (u)-[:UPLOADED]->(x) CREATE (x)-[:OF]->(o) CREATE (x)-[:ON]->(s)"
    " FOREACH (g IN m.grasps | CREATE (x)-[:USED]->(gn:Grasp) SET gn = g)"
    " FOREACH (img IN m.images | " + FILE_MERGE.format(v="img") + " CREATE (x)-[:IMAGE]->(f))"
    " WITH x, m"
    " CALL (x, m) { UNWIND m.outputs AS so MATCH (e:SetupElement {key: so.element_key})"
    "   CREATE (x)-[:HAS_OUTPUT]->(n:SensorOutput)-[:FROM]->(e) SET n = so.props"
    "   FOREACH (sf IN so.files | " + FILE_MERGE.format(v="sf") + " CREATE (n)-[:STORED_IN]->(f))"
    " }"
    " CALL (x, m) { UNWIND m.estimates AS es MATCH (p:Property {name: es.property})"
    "   CREATE (x)-[:PRODUCED]->(n:Estimate)-[:OF_PROPERTY]->(p) SET n = es.props"
    "   FOREACH (aid IN es.algorithms | MERGE (a:Algorithm {id: aid}) CREATE (n)-[:BY]->(a))"
    "   FOREACH (el IN es.elements | CREATE (n)-[:HAS_ELEMENT]->(en:EstimateElement)"
    "     SET en = el.props"
    "     FOREACH (ef IN el.files | "
    + FILE_MERGE.format(v="ef")
    + " CREATE (en)-[:STORED_IN]->(f)))"
    + " WITH n, es, x"
    + LABEL_MERGE.format(field="categories", label="Category")
    + LABEL_MERGE.format(field="materials", label="Material")
    + " }"
)


CREATE_GRASPS = (
    "MATCH (o:ObjectInstance {id: $object_id}) UNWIND $proposals AS p"
    " CREATE (g:GraspProposal)-[:FOR]->(o) SET g = p.props"
    " FOREACH (aid IN p.algorithms | MERGE (a:Algorithm {id: aid}) CREATE (g)-[:BY]->(a))"
)


#: Continues a query that has bound ``g``, a GraspProposal: one row per proposal.
GRASP_RETURN = (
    " MATCH (g)-[:FOR]->(o:ObjectInstance) OPTIONAL MATCH (g)-[:BY]->(a:Algorithm)"
    " OPTIONAL MATCH (g)-[:EXECUTED_BY]->(m:Measurement) OPTIONAL MATCH (u:User {id: g.owner_id})"
    " RETURN g {.*} AS g, o.id AS object_id, a {.*} AS a, m.id AS measurement_id,"
    " u.username AS owner"
)


#: Continues a query that has bound ``m``, a Measurement, with what ``MEASUREMENT`` reads.
MEASUREMENT_PARTS = (
    " MATCH (u:User)-[:UPLOADED]->(m) MATCH (m)-[:OF]->(o:ObjectInstance)"
    " MATCH (m)-[:ON]->(s:Setup)"
    " OPTIONAL MATCH (o)-[:INSTANCE_OF]->(c:Category)"
    " OPTIONAL MATCH (o)-[:STORED_IN]->(ofile:File)"
    " OPTIONAL MATCH (ou:User {id: o.owner_id})"
    " OPTIONAL MATCH (m)-[:IMAGE]->(img:File)"
    " OPTIONAL MATCH (m)-[:USED]->(g:Grasp)"
)


#: A measurement with all its parts but its setup's elements as one map (after
#: ``MEASUREMENT_PARTS``): read by ``measurement_record``. The setups are read once per query
#: (``SETUP``), not once per measurement: a page's measurements mostly share a few.
MEASUREMENT = (
    "{m: m {.*}, owner: u.username, o: o {.*}, category: c.name, oowner: ou.username,"
    " ofile: ofile {.*}, setup_id: s.id, image: img {.*},"
    " grasp: g {.*},"
    " outputs: COLLECT { MATCH (m)-[:HAS_OUTPUT]->(so:SensorOutput)-[:FROM]->(e:SetupElement)"
    "   OPTIONAL MATCH (so)-[:STORED_IN]->(f:File)"
    "   RETURN {so: so {.*}, eid: e.id, ename: e.name, file: f {.*},"
    "   sample_count: size(so.values)} },"
    " estimates: COLLECT { MATCH (m)-[:PRODUCED]->(x:Estimate)-[:OF_PROPERTY]->(p:Property)"
    "   OPTIONAL MATCH (x)-[:BY]->(a:Algorithm)"
    "   RETURN {x: x {.*}, property: p.name, a: a {.*},"
    "   elements: COLLECT { MATCH (x)-[:HAS_ELEMENT]->(el:EstimateElement)"
    "     OPTIONAL MATCH (el)-[:STORED_IN]->(f:File)"
    "     RETURN {el: el {.*}, file: f {.*}} },"
    "   probs: COLLECT { MATCH (x)-[r:P]->(l) RETURN {label: l.name, p: r.p,"
    "     position: r.position, kind: CASE WHEN l:Category THEN 'category' ELSE 'material' END} }"
    "   } }"
    "}"
)


#: ``MEASUREMENT`` without the samples of the series (``sample_count`` still read).
MEASUREMENT_WITHOUT_SERIES = MEASUREMENT.replace("{so: so {.*},", "{so: so {.*, values: null},")


def measurement_map(series: bool) -> str:
    """``MEASUREMENT``, or ``MEASUREMENT_WITHOUT_SERIES`` when ``series`` is False."""
    return MEASUREMENT if series else MEASUREMENT_WITHOUT_SERIES


#: Measurements by id (``$ids``): one row of ``rows`` (``MEASUREMENT`` maps) and ``setups``
#: (the ``SETUP`` maps of their setups).
READ_MEASUREMENTS = (
    "UNWIND $ids AS mid MATCH (m:Measurement {id: mid})"
    + MEASUREMENT_PARTS
    + " WITH collect("
    + MEASUREMENT
    + ") AS rows, collect(DISTINCT s) AS used"
    + " CALL (used) { UNWIND used AS s RETURN collect("
    + SETUP
    + ") AS setups }"
    + " RETURN rows, setups"
)

#: Continues a page query that has bound ``page`` (its Measurement nodes) with ``setups``,
#: the ``SETUP`` maps of their setups.
PAGE_SETUPS = (
    " CALL (page) { UNWIND page AS m MATCH (m)-[:ON]->(s:Setup) WITH DISTINCT s"
    " RETURN collect(" + SETUP + ") AS setups }"
)

#: ``READ_MEASUREMENTS`` without the samples of the series.
READ_MEASUREMENTS_WITHOUT_SERIES = READ_MEASUREMENTS.replace(
    MEASUREMENT, MEASUREMENT_WITHOUT_SERIES
)


def output_record(r: Mapping[str, Any]) -> SensorOutputRecord:
    """The sensor output of a row of the measurement read."""
    so = r["so"]
    return SensorOutputRecord(
        so["id"],
        r["eid"],
        r["ename"],
        so["quantity"],
        so.get("unit"),
        tuple(so["values"]) if so.get("has_values") and so.get("values") is not None else None,
        file_record(r["file"], so.get("file_name")),
        loads_or_none(so.get("parameters")),
        r.get("sample_count"),
    )


def estimate_record(r: Mapping[str, Any], measurement_id: str) -> EstimateRecord:
    """The estimate of a row of the measurement read."""
    x = r["x"]
    elements = sorted(r["elements"], key=lambda e: e["el"]["position"])
    probs = sorted(r["probs"], key=lambda p: p["position"])
    a = r["a"]
    return EstimateRecord(
        x["id"],
        measurement_id,
        r["property"],
        x["kind"],
        x.get("method"),
        bool(x["ground_truth"]),
        AlgorithmRecord(a["repository"], a.get("version")) if a else None,
        tuple(
            EstimateElementRecord(
                e["el"]["name"],
                e["el"]["mean"],
                e["el"].get("std"),
                e["el"]["unit"],
                e["el"].get("input_unit"),
                loads_or_none(e["el"].get("other")),
                file_record(e["file"], e["el"].get("file_name")),
            )
            for e in elements
        ),
        tuple(LabelProbabilityRecord(p["label"], p["kind"], p["p"]) for p in probs),
        loads_or_none(x.get("other")),
    )


def measurement_records(
    rows: Sequence[Mapping[str, Any]], setups: Sequence[Mapping[str, Any]]
) -> dict[str, MeasurementRecord]:
    """The records of ``MEASUREMENT`` maps with the ``SETUP`` maps of their setups, by id."""
    by_id = setup_records(setups)
    return {r["m"]["id"]: measurement_record(r, by_id[r["setup_id"]]) for r in rows}


def measurement_record(r: Mapping[str, Any], setup: SetupRecord) -> MeasurementRecord:
    """The record of a ``MEASUREMENT`` map, whose setup is ``setup``."""
    m = r["m"]
    mid = m["id"]
    g = r["grasp"]
    outputs = sorted(r["outputs"], key=lambda o: o["so"]["position"])
    estimates = sorted(r["estimates"], key=lambda e: e["x"]["position"])
    return MeasurementRecord(
        id=mid,
        upload_id=m["upload_id"],
        created=parse_time(m["created"]),
        measured_at=read_stored_time(m.get("measured_at"), f"measurement {m['id']}"),
        owner=r["owner"],
        object_instance=object_record(r["o"], r["category"], r["ofile"], r["oowner"]),
        setup=setup,
        sensor_outputs=tuple(output_record(o) for o in outputs),
        estimates=tuple(estimate_record(e, mid) for e in estimates),
        grasp=GraspRecord(
            vec3(g["translation"]),
            vec4(g["rotation"]),
            g.get("grasped"),
            g.get("closing_speed"),
            g.get("max_effort"),
            g.get("effort_unit"),
        )
        if g
        else None,
        object_pose=pose(m, "object_pose"),
        gripper_pose=pose(m, "gripper_pose"),
        ground_truth=bool(m["ground_truth"]),
        method=m.get("method"),
        image=file_record(r["image"], m.get("image_name")),
    )
