"""Write the bad-input corpus (``tests/corpus/*.jsonl``) from a valid document.

Run ``python tests/corpus/make_corpus.py`` after changing it; the JSONL files are committed so
that a case is reviewable data, not code. Each line is one case::

    {"id": ..., "about": ..., "request": {...},
     "expect": {"status": ..., "code": ..., "field": ...}}

``request.kind`` is ``upload`` (``document`` sent to ``uploadMeasurement``, or with ``batch`` to
``uploadMeasurements``; ``files`` maps names to text content), ``graphql`` (a query and its
variables), ``raw`` (a body sent as it is, ``body`` text or ``body_hex`` bytes) or ``multipart``
(``operations``, ``map`` and ``files`` as the GraphQL multipart spec sends them). A
``{"$repeat": v, "$times": n}`` object stands for a list of ``n`` copies of ``v`` (huge
arrays stay small on disk); ``pad_to_limit`` pads a raw body past the server's size limit.
``token`` is ``valid`` (the default), ``none`` or a literal ``Authorization`` header.
Multipart requests carry ``GraphQL-Require-Preflight: 1`` unless ``preflight`` is false;
``headers`` adds headers to a ``multipart`` or ``graphql`` request.
``expect.field`` is the field path that ``extensions.fields`` must name (BAD_USER_INPUT) or,
for other codes, a phrase the message must contain.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent

UPLOAD = (
    "mutation U($document: JSONObject!, $files: [FileInput!]) {"
    " uploadMeasurement(document: $document, files: $files) { accepted uploadId } }"
)


def base() -> dict[str, Any]:
    """A valid document that exercises every part (files are added by the test)."""
    return {
        "upload_id": "corpus-base",
        "object_instance": {
            "dataset": "corpus",
            "dataset_id": "obj_1",
            "common_name": "corpus mug",
            "category": "mug",
        },
        "setup": [
            {"type": "gripper", "name": "robotiq_2f85", "output_quantities": ["position"]},
            {"type": "camera", "name": "intel_d435", "output_quantities": ["image"]},
            {"type": "arm", "name": "kinova_gen3_6dof"},
        ],
        "method": "elasticity",
        "sensor_outputs": [
            {"sensor": "robotiq_2f85", "quantity": "position", "values": [0.1, 0.2, 0.3]},
            {"sensor": "intel_d435", "quantity": "image", "file": "img.png"},
        ],
        "estimates": [
            {"property": "mass", "elements": [{"mean": 0.3, "std": 0.01, "unit": "kg"}]},
            {
                "property": "material",
                "probabilities": [{"label": "ceramic", "p": 0.7}, {"label": "glass", "p": 0.3}],
            },
        ],
        "object_pose": {
            "translation": [0.4, 0.0, 0.1],
            "rotation": {"quaternion": [0.0, 0.0, 0.0, 1.0]},
        },
        "gripper_pose": {
            "translation": [0.4, 0.0, 0.2],
            "rotation": {"euler": [180.0, 0.0, 0.0], "unit": "deg"},
            "grasped": True,
        },
        "grasp": {
            "translation": [0.0, 0.0, 0.05],
            "rotation": {"quaternion": [0.0, 0.0, 0.0, 1.0]},
            "grasped": True,
        },
    }


BASE_FILES = {"img.png": "not really a png"}


def at(doc: Any, path: list[str | int]) -> Any:
    for key in path:
        doc = doc[key]
    return doc


def show(path: list[str | int]) -> str:
    out = ""
    for key in path:
        out += f"[{key}]" if isinstance(key, int) else (f".{key}" if out else key)
    return out


def broken(path: list[str | int], value: Any, remove: bool = False) -> dict[str, Any]:
    doc = base()
    parent = at(doc, path[:-1])
    if remove:
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    return doc


CASES: dict[str, list[dict[str, Any]]] = {}


def case(
    group: str,
    cid: str,
    about: str,
    request: dict[str, Any],
    status: int,
    code: str,
    field: str,
) -> None:
    """Add one case to ``group``."""
    if request.get("kind") == "upload":
        doc = request.get("document")
        if isinstance(doc, dict) and doc.get("upload_id") == "corpus-base":
            doc["upload_id"] = f"corpus-{group}-{cid}"
        request.setdefault("files", dict(BASE_FILES))
    CASES.setdefault(group, []).append(
        {
            "id": f"{group}/{cid}",
            "about": about,
            "request": request,
            "expect": {"status": status, "code": code, "field": field},
        }
    )


def upload(doc: Any, **extra: Any) -> dict[str, Any]:
    return {"kind": "upload", "document": doc, **extra}


def bad_doc(group: str, cid: str, about: str, doc: Any, field: str, **extra: Any) -> None:
    case(group, cid, about, upload(doc, **extra), 200, "BAD_USER_INPUT", field)


def legacy_2022() -> None:
    """Each crash case and silent acceptance of the 2022 server's upload validation, in ipalm's
    API."""
    g = "crash2022"
    legacy: dict[str, Any] = {
        "measurement": {"setup": [], "sensor_outputs": {}, "object_instance": {}}
    }
    bad_doc(g, "no-measurement", "2022: no `measurement` part (IndexError)", {}, "object_instance")
    bad_doc(g, "legacy-shape", "2022: the nested 2022 payload as a document", legacy, "measurement")
    case(
        g,
        "non-json-body",
        "2022: a body that is not JSON (JSONDecodeError)",
        {"kind": "raw", "content_type": "application/json", "body": '{"query": "mutation {'},
        400,
        "BAD_REQUEST",
        "not JSON",
    )
    case(
        g,
        "document-as-string",
        "2022: the measurement as a JSON string (the 2022 form field)",
        upload(json.dumps(base())),
        200,
        "BAD_USER_INPUT",
        "JSON object",
    )
    for cid, value in [("string", "banana"), ("list", ["banana"]), ("number", 3), ("null", None)]:
        bad_doc(
            g,
            f"object-instance-{cid}",
            "2022: object_instance not an object",
            broken(["object_instance"], value),
            "object_instance",
        )
    bad_doc(
        g,
        "values-dict",
        "2022: sensor values as a dict",
        broken(["sensor_outputs", 0, "values"], {"a": 1}),
        "sensor_outputs[0].values",
    )
    bad_doc(
        g,
        "elements-dict",
        "2022: estimate elements as a dict",
        broken(["estimates", 0, "elements"], {"mean": 1, "std": 1, "unit": "kg"}),
        "estimates[0].elements",
    )
    bad_doc(
        g,
        "estimates-not-list",
        "2022: entries not a list of dicts",
        broken(["estimates"], ["mass"]),
        "estimates[0]",
    )
    for cid, value in [("text", "heavy"), ("numeric-string", "0.3"), ("bool", True)]:
        bad_doc(
            g,
            f"mean-{cid}",
            "2022: non-numeric mean (ValueError)",
            broken(["estimates", 0, "elements", 0, "mean"], value),
            "estimates[0].elements[0].mean",
        )
    bad_doc(
        g,
        "setup-name-null",
        "2022: a null setup element name (IntegrityError)",
        broken(["setup", 0, "name"], None),
        "setup[0].name",
    )
    bad_doc(
        g,
        "setup-name-missing",
        "2022: a setup element without a name",
        broken(["setup", 0, "name"], None, remove=True),
        "setup[0].name",
    )
    case(
        g,
        "anonymous",
        "2022: an anonymous upload (AnonymousUser as owner)",
        upload(base(), token="none"),
        200,
        "UNAUTHENTICATED",
        "token",
    )
    for cid, header in [
        ("token-scheme", "Token 0123456789abcdef"),
        ("basic-scheme", "Basic YWxpY2U6cGFzcw=="),
        ("bearer-unknown", "Bearer ipalm_not_a_token"),
        ("bearer-empty", "Bearer "),
    ]:
        case(
            g,
            cid,
            "2022: an `Authorization: Token` header (500)",
            upload(base(), token=header),
            401,
            "UNAUTHENTICATED",
            "token",
        )
    g = "silent2022"
    probs = [{"label": "ceramic", "p": 3.5}, {"label": "glass", "p": 3.5}]
    bad_doc(
        g,
        "prob-sum-7",
        "2022 accepted: probabilities summing to 7",
        broken(["estimates", 1, "probabilities"], probs),
        "estimates[1].probabilities[0].p",
    )
    probs = [{"label": "ceramic", "p": 0.5}, {"label": "glass", "p": 0.3}]
    bad_doc(
        g,
        "prob-sum-0.8",
        "probabilities summing to 0.8",
        broken(["estimates", 1, "probabilities"], probs),
        "estimates[1]",
    )
    bad_doc(
        g,
        "prob-negative",
        "a negative probability",
        broken(["estimates", 1, "probabilities", 0, "p"], -0.7),
        "estimates[1].probabilities[0].p",
    )
    bad_doc(
        g,
        "std-negative",
        "2022 accepted: a negative std",
        broken(["estimates", 0, "elements", 0, "std"], -0.01),
        "estimates[0].elements[0].std",
    )
    for cid, where in [("mean", "mean"), ("std", "std")]:
        bad_doc(
            g,
            f"huge-{cid}",
            "2022 accepted: 1e308",
            broken(["estimates", 0, "elements", 0, where], 1e308),
            f"estimates[0].elements[0].{where}",
        )
    bad_doc(
        g,
        "huge-sample",
        "1e308 in a sensor series",
        broken(["sensor_outputs", 0, "values"], [0.1, 1e308]),
        "sensor_outputs[0].values[1]",
    )
    bad_doc(
        g,
        "huge-translation",
        "1e308 in a pose",
        broken(["object_pose", "translation"], [1e308, 0, 0]),
        "object_pose.translation[0]",
    )
    for token in ("NaN", "Infinity", "-Infinity"):
        body = json.dumps(
            {"query": UPLOAD, "variables": {"document": base(), "files": None}}
        ).replace('"mean": 0.3', f'"mean": {token}')
        case(
            g,
            f"{token.lower()}-token",
            f"2022 stored {token} as NULL",
            {"kind": "raw", "content_type": "application/json", "body": body},
            200,
            "BAD_USER_INPUT",
            "estimates[0].elements[0].mean",
        )
    bad_doc(
        g,
        "kind-bogus",
        "2022 accepted: an unknown entry type",
        broken(["estimates", 0, "kind"], "bogus"),
        "estimates[0].kind",
    )
    bad_doc(
        g,
        "property-bogus",
        "an unknown property",
        broken(["estimates", 0, "property"], "bogus"),
        "estimates[0].property",
    )
    bad_doc(
        g,
        "object-empty",
        "2022 accepted: an empty object instance",
        broken(["object_instance"], {}),
        "object_instance",
    )
    bad_doc(
        g,
        "object-empty-strings",
        "an object instance of empty strings",
        broken(["object_instance"], {"dataset": "", "dataset_id": "", "common_name": ""}),
        "object_instance",
    )
    doc = base()
    doc["grasp"] = {"position": [0, 0, 0.05], "rotation": {"quaternion": [0, 0, 0, 1]}}
    bad_doc(
        g, "grasp-position", "2022 dropped: a grasp given with `position`", doc, "grasp.position"
    )
    for where in ("", "object_instance", "setup[0]", "estimates[0]", "estimates[0].elements[0]"):
        doc = base()
        target: Any = doc
        for part in where.replace("[", ".").replace("]", "").split("."):
            if part:
                target = target[int(part)] if part.isdigit() else target[part]
        target["colour"] = "red"
        name = where.replace("[", "-").replace("]", "").replace(".", "-") or "top"
        bad_doc(
            g,
            f"unknown-key-{name}",
            "2022 ignored unknown keys",
            doc,
            f"{where}.colour" if where else "colour",
        )
    bad_doc(
        g,
        "sensor-not-in-setup",
        "a sensor output of a sensor the setup lacks",
        broken(["sensor_outputs", 0, "sensor"], "unknown_sensor"),
        "sensor_outputs[0].sensor",
    )
    bad_doc(
        g,
        "grasped-string",
        "grasp.grasped not a bool",
        broken(["grasp", "grasped"], "yes"),
        "grasp.grasped",
    )
    bad_doc(
        g,
        "ground-truth-string",
        "ground_truth not a bool",
        broken(["ground_truth"], "False"),
        "ground_truth",
    )


def paths() -> None:
    """File names that try to reach outside the file store, and files that do not match."""
    g = "paths"
    names = [
        "../../etc/passwd",
        "/etc/passwd",
        "..\\..\\windows\\system32\\config",
        "C:\\Users\\me\\img.png",
        "img.png/../../x",
        "img.png\x00.txt",
        "~/.ssh/id_rsa",
        "./img.png",
        "%2e%2e%2fimg.png",
        "file:///etc/passwd",
    ]
    for i, name in enumerate(names):
        doc = base()
        doc["sensor_outputs"][1]["file"] = name
        # the document refers to a name that no supplied file has
        bad_doc(
            g,
            f"ref-{i}",
            f"a document referring to {name!r}, not supplied",
            doc,
            "sensor_outputs[1].file",
        )
        # a supplied file whose name is a path trick, not referenced
        bad_doc(
            g,
            f"extra-{i}",
            f"a supplied file named {name!r} that nothing refers to",
            base(),
            f"files.{name}",
            files={**BASE_FILES, name: "x"},
        )
    bad_doc(
        g, "missing", "a referenced file not supplied", base(), "sensor_outputs[1].file", files={}
    )
    doc = base()
    doc["sensor_outputs"][1]["file"] = ""
    bad_doc(g, "empty-name", "an empty file name", doc, "sensor_outputs[1].file")
    doc = base()
    doc["sensor_outputs"][1]["file"] = "x" * 300
    bad_doc(g, "long-name", "a file name of 300 characters", doc, "sensor_outputs[1].file")
    doc = base()
    doc["sensor_outputs"][1]["values"] = [1.0]
    bad_doc(
        g, "file-and-values", "a sensor output with a file and values", doc, "sensor_outputs[1]"
    )
    doc = base()
    del doc["sensor_outputs"][0]["values"]
    bad_doc(g, "neither", "a sensor output with neither file nor values", doc, "sensor_outputs[0]")
    ops = json.dumps(
        {
            "query": UPLOAD,
            "variables": {"document": base(), "files": [{"name": "img.png", "file": None}]},
        }
    )
    for cid, mapping, field in [
        ("map-not-json", "{nope", "not JSON"),
        ("map-to-nowhere", json.dumps({"0": ["variables.nothere.0"]}), "missing"),
        ("map-unknown-part", json.dumps({"9": ["variables.files.0.file"]}), "missing"),
        ("map-string", json.dumps("x"), "JSON object"),
    ]:
        case(
            g,
            cid,
            "a multipart upload with a broken map",
            {
                "kind": "multipart",
                "operations": ops,
                "map": mapping,
                "files": {"0": ["img.png", "x"]},
            },
            400,
            "BAD_REQUEST",
            field,
        )
    case(
        g,
        "operations-not-json",
        "a multipart upload whose operations are not JSON",
        {
            "kind": "multipart",
            "operations": "{",
            "map": json.dumps({"0": ["variables.files.0.file"]}),
            "files": {"0": ["img.png", "x"]},
        },
        400,
        "BAD_REQUEST",
        "not JSON",
    )
    dup_ops = json.dumps(
        {
            "query": UPLOAD,
            "variables": {
                "document": base(),
                "files": [{"name": "img.png", "file": None}, {"name": "img.png", "file": None}],
            },
        }
    )
    case(
        g,
        "two-files-one-name",
        "two files with one name",
        {
            "kind": "multipart",
            "operations": dup_ops,
            "map": json.dumps({"0": ["variables.files.0.file"], "1": ["variables.files.1.file"]}),
            "files": {"0": ["img.png", "x"], "1": ["img.png", "y"]},
        },
        200,
        "BAD_USER_INPUT",
        "files[1].name",
    )


def units() -> None:
    """Units that do not fit the property, or are not units at all."""
    g = "units"
    for i, unit in enumerate(
        ["m", "s", "N", "kg/m^3", "parsec", "furlong", "", "kgg", "1/0", "kg**kg", "K", "Pa"]
    ):
        bad_doc(
            g,
            f"mass-{i}",
            f"mass in {unit!r}",
            broken(["estimates", 0, "elements", 0, "unit"], unit),
            "estimates[0].elements[0].unit",
        )
    # A sensor's quantity is free-form (no canonical unit), so only non-units are refused.
    for i, unit in enumerate(["banana", "kgg", "1/0"]):
        bad_doc(
            g,
            f"sensor-{i}",
            f"a gripper position series in {unit!r}",
            broken(["sensor_outputs", 0, "unit"], unit),
            "sensor_outputs[0].unit",
        )
    doc = base()
    doc["estimates"][0] = {
        "property": "size",
        "elements": [{"name": "w", "mean": 0.1, "std": 0.01, "unit": "m"}],
    }
    bad_doc(
        g, "size-element-name", "a size element not x, y or z", doc, "estimates[0].elements[0].name"
    )
    doc = base()
    doc["estimates"][0]["elements"][0]["mean"] = -0.3
    bad_doc(g, "mass-negative", "a negative mass", doc, "estimates[0].elements[0].mean")
    bad_doc(
        g,
        "euler-unit",
        "an euler rotation in gradians",
        broken(["gripper_pose", "rotation", "unit"], "grad"),
        "gripper_pose.rotation.euler.unit",
    )
    bad_doc(
        g,
        "quaternion-norm",
        "a quaternion of norm 2",
        broken(["object_pose", "rotation", "quaternion"], [0, 0, 0, 2]),
        "object_pose.rotation.quaternion",
    )
    bad_doc(
        g,
        "quaternion-short",
        "a quaternion of 3 numbers",
        broken(["object_pose", "rotation", "quaternion"], [0, 0, 1]),
        "object_pose.rotation.quaternion",
    )
    bad_doc(
        g,
        "translation-short",
        "a translation of 2 numbers",
        broken(["grasp", "translation"], [0, 0]),
        "grasp.translation",
    )
    bad_doc(
        g,
        "measured-at-no-zone",
        "a time without a zone",
        broken(["measured_at"], "2024-01-01T10:00:00"),
        "measured_at",
    )
    bad_doc(
        g,
        "measured-at-nonsense",
        "a time that is not a time",
        broken(["measured_at"], "yesterday"),
        "measured_at",
    )


def sizes() -> None:
    """Huge arrays, long strings, deep nesting."""
    g = "sizes"
    bad_doc(
        g,
        "series-too-long",
        "an inline series over 1,000,000 samples",
        broken(["sensor_outputs", 0, "values"], {"$repeat": 0.0, "$times": 1_000_001}),
        "sensor_outputs[0].values",
    )
    bad_doc(
        g,
        "too-many-estimates",
        "over 10,000 estimates",
        broken(["estimates"], {"$repeat": base()["estimates"][0], "$times": 10_001}),
        "estimates",
    )
    bad_doc(
        g,
        "too-many-setup",
        "over 100 setup elements",
        broken(["setup"], [{"type": "arm", "name": f"a{i}"} for i in range(101)]),
        "setup",
    )
    bad_doc(
        g,
        "long-name",
        "a setup element name of 10,000 characters",
        broken(["setup", 2, "name"], "n" * 10_000),
        "setup[2].name",
    )
    bad_doc(
        g,
        "long-upload-id",
        "an upload id of 100,000 characters",
        broken(["upload_id"], "u" * 100_000),
        "upload_id",
    )
    bad_doc(g, "empty-setup", "an empty setup", broken(["setup"], []), "setup")
    for depth in (65, 100, 400):
        nested: Any = 1
        for _ in range(depth):
            nested = [nested]
        doc = base()
        doc["estimates"][0]["other"] = nested
        case(
            g,
            f"deep-{depth}",
            f"an estimate's `other` nested {depth} deep",
            upload(doc),
            400,
            "BAD_USER_INPUT",
            "variables.document.estimates[0].other",
        )
    body = '{"query": "{ me { username } }", "variables": {"a": ' + "[" * 5000 + "]" * 5000 + "}}"
    case(
        g,
        "deep-5000",
        "a body nested 5000 deep (beyond the JSON parser)",
        {"kind": "raw", "content_type": "application/json", "body": body},
        400,
        "BAD_USER_INPUT",
        "(body)",
    )
    case(
        g,
        "query-deep",
        "a query nested 3000 deep",
        {"kind": "graphql", "query": "{" + "me {" * 3000 + "username" + "}" * 3001},
        200,
        "GRAPHQL_PARSE_FAILED",
        "nested too deeply",
    )
    case(
        g,
        "body-too-large",
        "a body over the size limit",
        {"kind": "raw", "content_type": "application/json", "body": "x", "pad_to_limit": True},
        413,
        "PAYLOAD_TOO_LARGE",
        "larger than",
    )


def encodings() -> None:
    """Bodies that are not UTF-8, duplicate keys, wrong top-level shapes."""
    g = "json"
    good = json.dumps({"query": UPLOAD, "variables": {"document": base()}}).encode()
    for i, junk in enumerate(
        [b"\xff", b"\xc3\x28", b"\xed\xa0\x80", b"\xf8\x88\x80\x80\x80", b"\x80"]
    ):
        body = good.replace(b"corpus mug", b"corpus " + junk + b" mug")
        case(
            g,
            f"utf8-{i}",
            f"a body with the invalid UTF-8 bytes {junk!r}",
            {"kind": "raw", "content_type": "application/json", "body_hex": body.hex()},
            400,
            "BAD_REQUEST",
            "UTF-8",
        )
    case(
        g,
        "latin1",
        "a body in Latin-1",
        {
            "kind": "raw",
            "content_type": "application/json",
            "body_hex": good.replace(b"mug", "müg".encode("latin-1")).hex(),
        },
        400,
        "BAD_REQUEST",
        "UTF-8",
    )
    text = good.decode()
    for cid, old, new, field in [
        (
            "top",
            '"upload_id": "corpus-base"',
            '"upload_id": "a", "upload_id": "b"',
            "variables.document.upload_id",
        ),
        (
            "mean",
            '"mean": 0.3',
            '"mean": 0.3, "mean": "heavy"',
            "variables.document.estimates[0].elements[0].mean",
        ),
        (
            "object",
            '"category": "mug"',
            '"category": "mug", "category": "bowl"',
            "variables.document.object_instance.category",
        ),
        ("query", '{"query": ', '{"query": "{ me { username } }", "query": ', "query"),
        ("variables", '"variables": {', '"variables": {}, "variables": {', "variables"),
        (
            "p",
            '"p": 0.7',
            '"p": 0.7, "p": 0.3',
            "variables.document.estimates[1].probabilities[0].p",
        ),
    ]:
        assert old in text, old
        case(
            g,
            f"duplicate-{cid}",
            "a duplicate key (json.loads would keep the last one silently)",
            {"kind": "raw", "content_type": "application/json", "body": text.replace(old, new, 1)},
            400,
            "BAD_USER_INPUT",
            field,
        )
    for cid, text_body, field in [
        ("string", '"x"', "JSON object"),
        ("number", "42", "JSON object"),
        ("null", "null", "JSON object"),
        ("list", "[1, 2]", "Batching"),
        ("empty", "", "not JSON"),
        ("trailing", '{"query": "{ me { username } }"} x', "not JSON"),
        ("single-quotes", "{'query': '{ me { username } }'}", "not JSON"),
        ("no-query", "{}", "query"),
        ("query-number", '{"query": 5}', "query"),
    ]:
        case(
            g,
            f"body-{cid}",
            f"a body that is {cid}",
            {"kind": "raw", "content_type": "application/json", "body": text_body},
            400,
            "BAD_REQUEST",
            field,
        )
    case(
        g,
        "content-type",
        "an unsupported content type",
        {"kind": "raw", "content_type": "text/plain", "body": "{}"},
        400,
        "BAD_REQUEST",
        "content type",
    )
    case(
        g,
        "variables-string",
        "variables as a string",
        {
            "kind": "raw",
            "content_type": "application/json",
            "body": json.dumps({"query": UPLOAD, "variables": "x"}),
        },
        400,
        "BAD_REQUEST",
        "variables",
    )


def graphql() -> None:
    """GraphQL requests that are wrong in themselves."""
    g = "graphql"
    for cid, query, code, field in [
        ("syntax", "{ me { username }", "GRAPHQL_PARSE_FAILED", "Syntax Error"),
        ("unknown-field", "{ nothing }", "GRAPHQL_VALIDATION_FAILED", "nothing"),
        ("missing-variable", UPLOAD, "BAD_USER_INPUT", "$document"),
        ("page-size", "{ measurements(first: 100000) { totalCount } }", "BAD_USER_INPUT", "first"),
        ("page-size-0", "{ measurements(first: 0) { totalCount } }", "BAD_USER_INPUT", "first"),
        (
            "bad-cursor",
            '{ measurements(after: "garbage") { totalCount } }',
            "BAD_USER_INPUT",
            "after",
        ),
        ("bad-id", '{ node(id: "garbage") { id } }', "BAD_USER_INPUT", "id"),
        ("subscription", "subscription { x }", "GRAPHQL_VALIDATION_FAILED", "Subscription"),
    ]:
        case(g, cid, f"a query with {cid}", {"kind": "graphql", "query": query}, 200, code, field)
    for cid, variables, field in [
        ("document-null", {"document": None}, "$document"),
        ("document-list", {"document": [1]}, "$document"),
        ("document-number", {"document": 5}, "$document"),
        ("files-not-list", {"document": base(), "files": "img.png"}, "$files"),
        ("file-no-name", {"document": base(), "files": [{"file": None}]}, "$files"),
    ]:
        case(
            g,
            cid,
            f"upload variables with {cid}",
            {"kind": "graphql", "query": UPLOAD, "variables": variables},
            200,
            "BAD_USER_INPUT",
            field,
        )
    batch = (
        "mutation B($uploads: [UploadInput!]!)"
        " { uploadMeasurements(uploads: $uploads) { accepted } }"
    )
    case(
        g,
        "batch-unauthenticated",
        "a batch upload without a token",
        {
            "kind": "graphql",
            "query": batch,
            "variables": {"uploads": [{"document": base()}]},
            "token": "none",
        },
        200,
        "UNAUTHENTICATED",
        "token",
    )
    case(
        g,
        "delete-unauthenticated",
        "a delete without a token",
        {
            "kind": "graphql",
            "query": 'mutation { deleteMeasurement(id: "TWVhc3VyZW1lbnQ6MQ==") { deleted } }',
            "token": "none",
        },
        200,
        "UNAUTHENTICATED",
        "token",
    )


def batches() -> None:
    """Broken documents inside a batch: refused alone, reported in the result."""
    g = "batch"
    for cid, doc, field in [
        (
            "mean",
            broken(["estimates", 0, "elements", 0, "mean"], "x"),
            "estimates[0].elements[0].mean",
        ),
        (
            "unit",
            broken(["estimates", 0, "elements", 0, "unit"], "m"),
            "estimates[0].elements[0].unit",
        ),
        (
            "prob",
            broken(["estimates", 1, "probabilities", 0, "p"], 7),
            "estimates[1].probabilities[0].p",
        ),
        ("object", broken(["object_instance"], {}), "object_instance"),
        ("sensor", broken(["sensor_outputs", 0, "sensor"], "nope"), "sensor_outputs[0].sensor"),
    ]:
        bad_doc(g, cid, f"a batch whose only document has a bad {cid}", doc, field, batch=True)


def systematic() -> None:
    """Every leaf of the valid document replaced by values of the wrong type."""
    g = "leaf"
    doc = base()
    leaves: list[tuple[list[str | int], Any]] = []

    def walk(node: Any, path: list[str | int]) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                walk(v, [*path, k])
        elif isinstance(node, list) and node and not all(isinstance(v, float | int) for v in node):
            for i, v in enumerate(node):
                walk(v, [*path, i])
        else:
            leaves.append((path, node))

    walk(doc, [])
    for path, value in leaves:
        if isinstance(value, bool):
            wrong = ["true", 1, "yes"]
        elif isinstance(value, int | float):
            wrong = ["1", [1], {"v": 1}]
        elif isinstance(value, str):
            wrong = [1, ["x"], {"x": 1}]
        else:  # a list of numbers
            wrong = ["1, 2, 3", [["x"]], {"0": 1}]
        for j, w in enumerate(wrong):
            if path[-1] in ("category",) and w is None:
                continue
            name = show(path)
            field = name
            if len(path) >= 2 and path[-2] == "rotation" and path[-1] in ("unit", "order"):
                field = show([*path[:-1], "euler", path[-1]])  # the server's path
            if isinstance(value, list) and isinstance(w, list):
                field = f"{name}[0]"
            bad_doc(g, f"{name}-{j}", f"{name} set to {w!r}", broken(path, w), field)


def hardening_cost() -> None:
    """Queries over the anonymous budget (the 2026 probe's): refused before they run."""
    g = "hardening-cost"
    probe = "categories{instances(first:500){edges{node{measurements(first:500){totalCount}}}}}"
    nested = (
        "measurements(first: 200) { edges { node { objectInstance { measurements(first: 200)"
        " { edges { node { sensorOutputs { values } } } } } } } }"
    )
    for cid, query in [
        ("categories-instances-measurements", "{" + probe + "}"),
        ("thirty-aliases", "{ " + " ".join(f"a{i}: {probe}" for i in range(30)) + " }"),
        ("nested-series", "{ " + nested + " }"),
        (
            "fragments",
            "fragment M on ObjectInstance { measurements(first: 500) { totalCount } } "
            "{ categories { instances(first: 500) { edges { node { ...M } } } } }",
        ),
    ]:
        request = {"kind": "graphql", "query": query}
        case(g, cid, f"an expensive query: {cid}", request, 200, "QUERY_TOO_COSTLY", "budget")


# -- hardening-http: the HTTP layer's findings of issue 21 (one request each) ---------------


def hardening_http() -> None:
    """Bad multipart maps, huge integers, a forgeable multipart request, Upload arguments
    given values."""
    g = "hardening-http"
    ops = json.dumps(
        {
            "query": UPLOAD,
            "variables": {
                "document": base(),
                "files": [{"name": "img.png", "file": None}],
                "text": "a string",
                "nothing": None,
            },
        }
    )
    map_cases: list[tuple[str, list[Any], str]] = [
        ("map-past-the-list", ["variables.files.5.file"], "index 5 is missing"),
        ("map-not-an-index", ["variables.files.x.file"], "'x' is not an index"),
        ("map-through-a-string", ["variables.text.x"], "is str"),
        ("map-through-null", ["variables.nothing.x"], "is null"),
        ("map-onto-a-value", ["variables.files.0.name"], "must hold null"),
        ("map-paths-not-strings", [5], "list of paths"),
    ]
    for cid, paths, field in map_cases:
        case(
            g,
            cid,
            f"a multipart map path {paths[0]!r}",
            {
                "kind": "multipart",
                "operations": ops,
                "map": json.dumps({"0": paths}),
                "files": {"0": ["img.png", "x"]},
            },
            400,
            "BAD_REQUEST",
            field,
        )
    case(
        g,
        "map-a-list",
        "a multipart map that is a list",
        {
            "kind": "multipart",
            "operations": ops,
            "map": "[5]",
            "files": {"0": ["img.png", "x"]},
        },
        400,
        "BAD_REQUEST",
        "JSON object",
    )
    case(
        g,
        "integer-5000-digits",
        "a JSON integer of 5000 digits (over Python's limit of 4300)",
        {
            "kind": "raw",
            "content_type": "application/json",
            "body": '{"query": "{ __typename }", "variables": {"n": ' + "9" * 5000 + "}}",
        },
        400,
        "BAD_REQUEST",
        "4300 digits",
    )
    case(
        g,
        "multipart-without-preflight",
        "a multipart request a cross-site form could send (no non-simple header)",
        {
            "kind": "multipart",
            "operations": ops,
            "map": json.dumps({"0": ["variables.files.0.file"]}),
            "files": {"0": ["img.png", "x"]},
            "preflight": False,
            "headers": {"Origin": "http://evil.example"},
        },
        400,
        "BAD_REQUEST",
        "GraphQL-Require-Preflight",
    )
    submit = (
        'mutation { submitBenchmark(task: "ycb-mass", setup: "s", algorithm: "https://x.org/a",'
        ' modality: "depth", file: %s) { accepted } }'
    )
    one = (
        'mutation { uploadMeasurement(document: {}, files: [{name: "a", file: %s}]) { accepted } }'
    )
    for cid, query, field in [
        ("submit-file-string", submit % '"abc"', "file"),
        ("submit-file-object", submit % "{a: 1}", "file"),
        ("upload-file-string", one % '"x"', "files[0].file"),
        ("upload-file-object", one % "{}", "files[0].file"),
    ]:
        case(
            g,
            cid,
            "an Upload argument given a value",
            {"kind": "graphql", "query": query},
            200,
            "BAD_USER_INPUT",
            field,
        )
    for cid, value in [("upload-variable-string", "x"), ("upload-variable-object", {"read": 1})]:
        case(
            g,
            cid,
            "an Upload given in the JSON variables",
            {
                "kind": "graphql",
                "query": "mutation($f: [FileInput!]) { uploadMeasurement(document: {},"
                " files: $f) { accepted } }",
                "variables": {"f": [{"name": "a", "file": value}]},
            },
            200,
            "BAD_USER_INPUT",
            "files[0].file",
        )
    case(
        g,
        "unknown-token",
        "an unknown bearer token",
        {"kind": "graphql", "query": "{ __typename }", "token": "Bearer ipalm_unknown"},
        401,
        "UNAUTHENTICATED",
        "token",
    )


# -- end of hardening-http -------------------------------------------------------------------


# -- hardening-docs-store: times, names, numbers, ids (issue 21) ---------------------------


def hardening_docs_store() -> None:
    """Times out of range, control and invisible characters in names, numbers beyond the cap
    anywhere, global IDs of the wrong type."""
    g = "hardening-docs-store"
    for cid, value in [
        ("year-1", "0001-01-01T00:00:00+00:00"),
        ("year-999", "0999-06-01T00:00:00+00:00"),
        ("year-999-by-offset", "1000-01-01T00:30+01:00"),
        ("year-0-by-offset", "0001-01-01T00:00:00+05:00"),
        ("year-10000-by-offset", "9999-12-31T23:59:59-23:59"),
        ("year-1899", "1899-12-31T23:59:59Z"),
        ("year-2200", "2200-01-01T00:00:00Z"),
    ]:
        bad_doc(g, f"measured-at-{cid}", f"measured_at {value}", broken(["measured_at"], value),
                "measured_at")  # fmt: skip
    listing = "query($f: MeasurementFilterInput) { measurements(filter: $f) { totalCount } }"
    for cid, argument, value in [
        ("after-year-1", "createdAfter", "0001-01-01T00:00:00+00:00"),
        ("before-year-10000", "createdBefore", "9999-12-31T23:59:59-23:59"),
        ("after-year-0", "createdAfter", "0001-01-01T00:00:00+05:00"),
    ]:
        case(g, f"filter-{cid}", f"{argument} {value}",
             {"kind": "graphql", "query": listing, "variables": {"f": {argument: value}}},
             200, "BAD_USER_INPUT", f"filter.{argument}")  # fmt: skip
    characters = {"nul": "\x00", "esc": "\x1b", "zwsp": "\u200b", "bom": "\ufeff",
                  "rlo": "\u202e", "newline": "\n"}  # fmt: skip
    fields: list[list[str | int]] = [
        ["object_instance", "category"],
        ["object_instance", "common_name"],
        ["setup", 0, "name"],
        ["estimates", 1, "probabilities", 0, "label"],
    ]
    for name, char in characters.items():
        for path in fields:
            value = f"m{char}ug"
            doc = broken(path, value)
            if path[0] == "setup":  # the output naming the element must name it the same way
                doc["sensor_outputs"][0]["sensor"] = value
            bad_doc(g, f"{name}-in-{show(path)}", f"{show(path)} with {name}", doc, show(path))
    numbers: list[tuple[str, list[str | int], dict[str, Any], str]] = [
        ("other-1e308", ["object_instance", "other"], {"volume": 1e308}, "volume"),
        ("other-big-int", ["object_instance", "other"], {"volume": 10**400}, "volume"),
        ("parameters-1e308", ["setup", 0, "parameters"], {"gain": -1e308}, "gain"),
        ("estimate-other-1e101", ["estimates", 0, "other"], {"n": [1, 1e101]}, "n[1]"),
    ]
    for cid, where, holding, inside in numbers:
        bad_doc(g, cid, f"{show(where)} holding {holding}", broken(where, holding),
                f"{show(where)}.{inside}")  # fmt: skip
    measurement_gid = "TWVhc3VyZW1lbnQ6MQ=="  # Measurement:1
    bad_doc(g, "object-id-of-a-measurement", "object_instance.id naming a Measurement",
            broken(["object_instance"], {"id": measurement_gid}), "object_instance.id")  # fmt: skip
    upsert = "mutation($i: JSONObject!) { upsertObjectInstance(input: $i) { created } }"
    for cid, given, field in [
        ("upsert-id-of-a-setup", {"id": "U2V0dXA6MQ=="}, "object_instance.id"),  # Setup:1
        ("upsert-zero-width", {"maker": "CTU", "common_name": "sp\u200bonge"},
         "object_instance.common_name"),
    ]:  # fmt: skip
        case(g, cid, f"upsertObjectInstance with {given}",
             {"kind": "graphql", "query": upsert, "variables": {"i": given}},
             200, "BAD_USER_INPUT", field)  # fmt: skip
    case(g, "delete-with-an-object-id", "deleteMeasurement given an ObjectInstance's ID",
         {"kind": "graphql", "variables": {},
          "query": 'mutation { deleteMeasurement(id: "T2JqZWN0SW5zdGFuY2U6MQ==") { deleted } }'},
         200, "BAD_USER_INPUT", "id")  # fmt: skip
    outcome = (
        'mutation($h: Float) { recordGraspOutcome(proposal: "R3Jhc3BQcm9wb3NhbDox",'
        " success: true, liftedHeight: $h) { id } }"
    )
    for cid, height in [("lifted-1e308", 1e308), ("lifted-minus-1e101", -1e101)]:
        case(g, cid, f"recordGraspOutcome(liftedHeight: {height})",
             {"kind": "graphql", "query": outcome, "variables": {"h": height}},
             200, "BAD_USER_INPUT", "liftedHeight")  # fmt: skip


# -- hardening-accounts: accounts, benchmark submissions, same-object links, free objects ----

SUBMIT_BENCHMARK = (
    "mutation S($setup: String!, $algorithm: String!, $csv: String!) {"
    ' submitBenchmark(task: "ycb-mass", setup: $setup, algorithm: $algorithm,'
    ' modality: "rgb", csv: $csv) { accepted } }'
)
REGISTER = "mutation R($input: RegisterInput!) { register(input: $input) { username } }"


def hardening_accounts() -> None:
    """Requests of the accounts/benchmark hardening (issue 21) that must be refused."""
    g = "hardening-accounts"
    header = "dataset,dataset_id,trial,mean,std,unit,time_s\n"
    good = header + "ycb,011_banana,0,66,2,g,0.5\n"
    for cid, setup, algorithm, csv, field in [
        (
            "bench-inf",
            "lab",
            "https://a.org",
            header + "ycb,001_chips_can,0,1e308,1e308,kg,1\n",
            "file.line 2.mean",
        ),
        (
            "bench-huge-mean",
            "lab",
            "https://a.org",
            header + "ycb,011_banana,0,1e101,,kg,\n",
            "file.line 2.mean",
        ),
        ("bench-long-setup", "x" * 1_000, "https://a.org", good, "setup"),
        ("bench-long-algorithm", "lab", "https://a.org/" + "a" * 1_000, good, "algorithm"),
        ("bench-javascript-url", "lab", "javascript:alert(1)", good, "algorithm"),
    ]:
        variables = {"setup": setup, "algorithm": algorithm, "csv": csv}
        request = {"kind": "graphql", "query": SUBMIT_BENCHMARK, "variables": variables}
        case(g, cid, f"submitBenchmark with {cid}", request, 200, "BAD_USER_INPUT", field)
    account = {"organization": "CTU", "password": "a long passphrase"}
    for cid, username, email in [
        ("register-username-case", "ALICE", "new@example.org"),
        ("register-email-case", "alice2", "ALICE@EXAMPLE.ORG"),
    ]:
        registration: dict[str, Any] = {"input": {**account, "username": username, "email": email}}
        request = {
            "kind": "graphql",
            "query": REGISTER,
            "variables": registration,
            "token": "none",
        }
        case(g, cid, f"{cid}: taken", request, 200, "CONFLICT", "already registered")
    missing = "U3VibWlzc2lvbjpub3Bl"  # Submission:nope
    case(
        g,
        "withdraw-unknown",
        "withdrawSubmission of no submission",
        {
            "kind": "graphql",
            "query": f'mutation {{ withdrawSubmission(id: "{missing}") {{ withdrawn }} }}',
        },
        200,
        "NOT_FOUND",
        "no such submission",
    )
    a, b = "T2JqZWN0SW5zdGFuY2U6YQ==", "T2JqZWN0SW5zdGFuY2U6Yg=="  # ObjectInstance:a, :b
    case(
        g,
        "unmark-unlinked",
        "unmarkSameObject of objects not linked",
        {
            "kind": "graphql",
            "query": f'mutation {{ unmarkSameObject(a: "{a}", b: "{b}") {{ commonName }} }}',
        },
        200,
        "NOT_FOUND",
        "not linked directly",
    )
    long_key = base()
    long_key["setup"][0]["parameters"] = {"k" * 10_000: 1}
    bad_doc(
        g,
        "parameters-long-key",
        "a setup parameter key of 10,000 characters",
        long_key,
        "setup[0].parameters",
    )
    many_keys = base()
    many_keys["object_instance"]["other"] = {f"k{i}": i for i in range(1001)}
    bad_doc(
        g, "other-many-keys", "an object's other with 1001 keys", many_keys, "object_instance.other"
    )


# -- newcomer-cli (issue 22): the ipalm format bundle sent as the document ------------------


def newcomer_cli() -> None:
    """A bundle of ``ipalm format`` as the document is read as its document; these are not."""
    g = "newcomer-cli"

    def bundle(cid: str, **changes: Any) -> dict[str, Any]:
        doc = base()
        doc["upload_id"] = f"corpus-{g}-{cid}"
        wrapper: dict[str, Any] = {
            "ipalm_upload": 1,
            "source": "experiment_1/mass_0",
            "document": doc,
            "files": {"img.png": "../lab/experiment_1/mass_0/data/img.png"},
            "notes": [],
        }
        wrapper.update(changes)
        return wrapper

    bad_doc(
        g, "bundle-version", "a bundle of version 2", bundle("v", ipalm_upload=2), "ipalm_upload"
    )
    bad_doc(
        g, "bundle-extra-key", "a bundle with a key bundles have not", bundle("k", extra=1), "extra"
    )
    bad_doc(
        g,
        "bundle-document-list",
        "a bundle whose document is a list",
        bundle("l", document=[]),
        "document",
    )
    inner = bundle("inner")
    inner["document"]["estimates"][0]["elements"][0]["mean"] = "heavy"
    bad_doc(
        g,
        "bundle-bad-mean",
        "a bundle whose document has a mean that is text: the path starts with document.",
        inner,
        "document.estimates[0].elements[0].mean",
    )


# -- newcomer-web (issue 22: ids, links) ---------------------------------------------------


def newcomer_web() -> None:
    """Requests of issue 22's web points that must be refused with their argument named."""
    g = "newcomer-web"
    measurement = "TWVhc3VyZW1lbnQ6MDEyMzQ1Njc4OWFiY2RlZjAxMjM0NTY3ODlhYg=="  # Measurement:0123...
    for cid, query, field in [
        ("node-truncated-id", '{ node(id: "18f2bcac") { id } }', "id"),
        ("node-id-with-ellipsis", '{ node(id: "…85994a12") { id } }', "id"),
        (
            "belief-of-a-measurement",
            f'{{ belief(objectInstance: "{measurement}", property: "mass") {{ instanceCount }} }}',
            "objectInstance",
        ),
        (
            "grasps-of-a-measurement",
            f'{{ graspProposals(objectInstance: "{measurement}") {{ totalCount }} }}',
            "objectInstance",
        ),
        (
            "filter-object-is-a-measurement",
            f'{{ measurements(filter: {{objectInstance: "{measurement}"}}) {{ totalCount }} }}',
            "filter.objectInstance",
        ),
    ]:
        request = {"kind": "graphql", "query": query}
        case(g, cid, f"{cid}: names its argument", request, 200, "BAD_USER_INPUT", field)
    good = "dataset,dataset_id,trial,mean,std,unit,time_s\nycb,011_banana,0,66,2,g,0.5\n"
    for cid, algorithm in [
        ("bench-pkg-of-another-package", "pkg:npm/left-pad@1.0.0#index.js"),
        ("bench-pkg-ipalm-with-space", "pkg:pypi/ipalm@0.1.0#ipalm/sim/actions.py x"),
        ("bench-pkg-ipalm-no-path", "pkg:pypi/ipalm@0.1.0"),
    ]:
        variables = {"setup": "lab", "algorithm": algorithm, "csv": good}
        submit: dict[str, Any] = {"kind": "graphql", "query": SUBMIT_BENCHMARK}
        submit["variables"] = variables
        case(g, cid, f"submitBenchmark with {cid}", submit, 200, "BAD_USER_INPUT", "algorithm")


# -- explore (issue 24: sensorModel, nextActions) -------------------------------------------


def explore() -> None:
    """sensorModel and nextActions with an unknown object, setup, action, or a bad argument."""
    import base64

    g = "explore"

    def gid(kind: str, raw: str) -> str:
        return base64.b64encode(f"{kind}:{raw}".encode()).decode()

    nxt = (
        "query N($o: ID!, $goal: [String!]!, $actions: [String!], $first: Int!) {"
        " nextActions(objectInstance: $o, goal: $goal, actions: $actions, first: $first)"
        " { stop ranking { action gain } notes } }"
    )
    sensor = (
        "query S($setup: ID!, $property: String!) { sensorModel(setup: $setup,"
        " property: $property) { method source } }"
    )
    for cid, variables, code, field in [
        (
            "unknown-object",
            {"o": gid("ObjectInstance", "nope-object"), "goal": ["material"], "first": 5},
            "NOT_FOUND",
            "nope-object",
        ),
        (
            "object-id-of-a-setup",
            {"o": gid("Setup", "x"), "goal": ["material"], "first": 5},
            "BAD_USER_INPUT",
            "objectInstance",
        ),
        (
            "no-goal",
            {"o": gid("ObjectInstance", "x"), "goal": [], "first": 5},
            "BAD_USER_INPUT",
            "goal",
        ),
        (
            "goal-twice",
            {"o": gid("ObjectInstance", "x"), "goal": ["material", "material"], "first": 5},
            "BAD_USER_INPUT",
            "goal[1]",
        ),
        (
            "first-0",
            {"o": gid("ObjectInstance", "x"), "goal": ["material"], "first": 0},
            "BAD_USER_INPUT",
            "first",
        ),
        (
            "first-too-many",
            {"o": gid("ObjectInstance", "x"), "goal": ["material"], "first": 101},
            "BAD_USER_INPUT",
            "first",
        ),
        (
            "action-without-setup",
            {
                "o": gid("ObjectInstance", "x"),
                "goal": ["material"],
                "actions": ["weigh"],
                "first": 5,
            },
            "NOT_FOUND",
            "actions[0]",
        ),
        (
            "action-setup-not-a-setup",
            {
                "o": gid("ObjectInstance", "x"),
                "goal": ["material"],
                "actions": [f"weigh@{gid('ObjectInstance', 'x')}"],
                "first": 5,
            },
            "BAD_USER_INPUT",
            "actions[0]",
        ),
    ]:
        case(
            g,
            cid,
            f"nextActions with {cid}",
            {"kind": "graphql", "query": nxt, "variables": variables},
            200,
            code,
            field,
        )
    for cid, sensor_vars, code, field in [
        (
            "unknown-setup",
            {"setup": gid("Setup", "nope-setup"), "property": "material"},
            "NOT_FOUND",
            "nope-setup",
        ),
        (
            "setup-id-of-an-object",
            {"setup": gid("ObjectInstance", "x"), "property": "mass"},
            "BAD_USER_INPUT",
            "setup",
        ),
    ]:
        case(
            g,
            cid,
            f"sensorModel with {cid}",
            {"kind": "graphql", "query": sensor, "variables": sensor_vars},
            200,
            code,
            field,
        )


# -- schemathesis probe of /graphql (bench/graphql_fuzz.py) ----------------------------------


def schemathesis_findings() -> None:
    """Requests of the schemathesis probe's findings that must be refused."""
    g = "schemathesis"
    missing = "U2V0dXA6bm8tc3VjaC1zZXR1cA=="  # Setup:no-such-setup
    case(
        g,
        "material-prior-unknown-setup",
        "materialPrior of a setup that does not exist (was answered as if no setup was given)",
        {
            "kind": "graphql",
            "query": (
                f'{{ materialPrior(material: "wood", property: "density", setup: "{missing}")'
                " { mean } }"
            ),
        },
        200,
        "NOT_FOUND",
        "no setup 'no-such-setup'",
    )


# -- end of the schemathesis probe's block ---------------------------------------------------


# -- the gripper registry and proposeGrasps (issue 25) ---------------------------------------

PROPOSE = (
    "mutation P($gripper: String!, $depth: Upload, $intrinsics: JSONObject) {"
    " proposeGrasps(gripper: $gripper, depth: $depth, intrinsics: $intrinsics)"
    " { candidates reason } }"
)
INTRINSICS: dict[str, Any] = {
    "fx": 600.0,
    "fy": 600.0,
    "cx": 2.0,
    "cy": 1.5,
    "width": 4,
    "height": 3,
}


def grippers() -> None:
    """Bad grippers for upsertGripper and bad files for proposeGrasps."""
    g = "grippers"
    upsert = "mutation G($i: GripperInput!) { upsertGripper(input: $i) { created } }"
    jaw = {
        "name": "corpus_jaw",
        "stroke": 0.1,
        "padWidth": 0.02,
        "padHeight": 0.03,
        "fingerDepth": 0.05,
        "palmSize": [0.08, 0.16, 0.06],
        "maxForce": 80.0,
        "padFriction": 0.6,
    }
    changes: list[tuple[str, dict[str, Any], str]] = [
        ("negative-stroke", {"stroke": -0.1}, "input.stroke"),
        ("short-fingers", {"fingerDepth": 0.01}, "input.fingerDepth"),
        ("two-palm-sides", {"palmSize": [0.1, 0.1]}, "input.palmSize"),
        ("name-with-spaces", {"name": "my jaw"}, "input.name"),
        ("source-of-nothing", {"sources": {"colour": "red"}}, "input.sources"),
    ]
    for cid, change, field in changes:
        case(
            g,
            cid,
            f"upsertGripper with {cid.replace('-', ' ')}",
            {"kind": "graphql", "query": upsert, "variables": {"i": {**jaw, **change}}},
            200,
            "BAD_USER_INPUT",
            field,
        )

    def propose(cid: str, about: str, variables: dict[str, Any], depth: str, field: str) -> None:
        ops = json.dumps({"query": PROPOSE, "variables": {"depth": None, **variables}})
        case(
            g,
            cid,
            about,
            {
                "kind": "multipart",
                "operations": ops,
                "map": json.dumps({"0": ["variables.depth"]}),
                "files": {"0": ["depth.png", depth]},
            },
            200,
            "BAD_USER_INPUT",
            field,
        )

    good: dict[str, Any] = {"gripper": "robotiq_2f85", "intrinsics": INTRINSICS}
    propose("depth-text", "a depth file that is text", good, "a depth image", "depth")
    propose(
        "unknown-gripper",
        "proposals for a gripper nobody registered",
        {**good, "gripper": "robotiq_3f"},
        "x",
        "gripper",
    )
    propose(
        "no-intrinsics",
        "a depth image without intrinsics",
        {"gripper": "robotiq_2f85"},
        "x",
        "intrinsics",
    )
    propose(
        "intrinsics-without-focal-length",
        "intrinsics whose fx is zero",
        {**good, "intrinsics": {**INTRINSICS, "fx": 0}},
        "x",
        "intrinsics.fx",
    )


def main() -> None:
    """Write every group to its JSONL file."""
    legacy_2022()
    paths()
    units()
    sizes()
    encodings()
    graphql()
    batches()
    systematic()
    hardening_cost()

    hardening_http()

    hardening_docs_store()

    hardening_accounts()

    newcomer_cli()

    newcomer_web()

    explore()

    schemathesis_findings()

    grippers()
    total = 0
    for group, cases in CASES.items():
        with (HERE / f"{group}.jsonl").open("w", encoding="utf-8") as f:
            for c in cases:
                f.write(json.dumps(c, ensure_ascii=True, separators=(",", ":")) + "\n")
        total += len(cases)
        print(f"{group}: {len(cases)}")
    print(f"total: {total}")


if __name__ == "__main__":
    main()
