"""Generated GraphQL requests against ``/graphql``: schemathesis in GraphQL mode, shared by
``bench/graphql_fuzz.py`` and ``tests/schema/test_graphql_fuzz.py``.

Every query and mutation field of the served schema is one operation. For each, schemathesis
(through hypothesis-graphql) generates whole documents: positive ones (valid GraphQL whose
argument values are random, the custom scalars drawn from ``scalar_strategies``) and negative
ones (arguments of the wrong type, missing required ones); arguments such as ``task`` or
``category`` often get a name the store holds (``BINDINGS``). Each is POSTed as JSON, once
with literal arguments and once with them as variables (``with_variables``), anonymously or
with a bearer token, and the probe counts per operation the requests, the HTTP 5xx answers
and the errors coded ``INTERNAL_SERVER_ERROR``: the service must answer every one of them with
a 2xx or 4xx and a coded error, never a 500 or an unexpected exception.

Generation is reproducible: a fixed seed (``DEFAULT_SEED``), hypothesis's example database off,
one bounded run of ``examples`` per operation and generation mode. The request bodies depend on
the ids and names the store holds (``collect_ids``, ``collect_vocabulary``), so the same store
contents give the same requests.
"""

from __future__ import annotations

import copy
import json
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import graphql
import hypothesis
import schemathesis
from hypothesis import HealthCheck, Phase, Verbosity
from hypothesis import strategies as st
from schemathesis import GenerationMode
from schemathesis.config import SchemathesisConfig
from schemathesis.graphql import nodes
from schemathesis.graphql.loaders import get_introspection_query

from ipalm.benchmark.submissions import scaled_truth_csv
from ipalm.benchmark.tasks import ycb_tasks
from ipalm.graph.globalids import ID_TYPES, to_global_id
from tests.samples import legacy_shaped_document

DEFAULT_SEED = 20_211
"""The seed of every run unless told otherwise (the bench's ``--seed``)."""

INTERNAL = "INTERNAL_SERVER_ERROR"

Post = Callable[[dict[str, Any], str | None], tuple[int, bytes]]
"""Send one JSON body to ``/graphql`` with an optional bearer token: (status, response body)."""

Mint = Callable[[], str]
"""Make a new bearer token of the probing user."""


# Keys of a GraphQL object literal must be GraphQL names.
NAMES = st.from_regex(r"\A[_A-Za-z][_0-9A-Za-z]{0,11}\Z")
DOCUMENT_KEYS = (
    "upload_id",
    "object_instance",
    "setup",
    "estimates",
    "sensor_outputs",
    "poses",
    "dataset",
    "dataset_id",
    "category",
    "common_name",
    "maker",
    "other",
    "name",
    "file",
)


def json_node(value: Any) -> graphql.ValueNode:
    """A JSON value as a GraphQL literal (object keys must be GraphQL names)."""
    if value is None:
        return nodes.Null
    if isinstance(value, bool):
        return nodes.Boolean(value)
    if isinstance(value, int):
        return nodes.Int(value)
    if isinstance(value, float):
        return nodes.Float(value)
    if isinstance(value, str):
        return nodes.String(value)
    if isinstance(value, list):
        return nodes.List([json_node(v) for v in value])
    if isinstance(value, dict):
        return nodes.Object(
            [
                graphql.ObjectFieldNode(name=graphql.NameNode(value=k), value=json_node(v))
                for k, v in value.items()
            ]
        )
    raise TypeError(f"not a JSON value: {value!r}")


def json_values() -> st.SearchStrategy[Any]:
    """Any JSON value: unbounded integers, finite floats, any text, nested lists and objects."""
    leaves = (
        st.none()
        | st.booleans()
        | st.integers()
        | st.floats(allow_nan=False, allow_infinity=False)
        | st.text(max_size=20)
    )
    return st.recursive(
        leaves,
        lambda children: (
            st.lists(children, max_size=4)
            | st.dictionaries(NAMES | st.sampled_from(DOCUMENT_KEYS), children, max_size=4)
        ),
        max_leaves=12,
    )


def _paths(value: Any, prefix: tuple[str | int, ...] = ()) -> Iterator[tuple[str | int, ...]]:
    if prefix:
        yield prefix
    if isinstance(value, dict):
        for key, child in value.items():
            yield from _paths(child, (*prefix, key))
    elif isinstance(value, list):
        for index, child in enumerate(value):
            yield from _paths(child, (*prefix, index))


@st.composite
def broken_documents(draw: st.DrawFn) -> dict[str, Any]:
    """A valid sample upload document (``tests/samples``) with one value replaced or removed
    (its keys are GraphQL names, so it survives the trip through a literal)."""
    # A copy: the sample documents share parts (the setup) with each other.
    document = copy.deepcopy(legacy_shaped_document(draw(st.integers(0, 7)), object_count=4))
    paths = list(_paths(document))
    path = draw(st.sampled_from(paths))
    parent: Any = document
    for step in path[:-1]:
        parent = parent[step]
    if draw(st.booleans()) and isinstance(parent, dict):
        del parent[path[-1]]
    else:
        parent[path[-1]] = draw(json_values())
    return document


def json_objects() -> st.SearchStrategy[graphql.ValueNode]:
    """``JSONObject``: mostly objects (random ones and broken upload documents), sometimes not
    an object at all (which must be refused by name)."""
    objects = st.dictionaries(NAMES | st.sampled_from(DOCUMENT_KEYS), json_values(), max_size=6)
    documents = broken_documents().map(json_node)
    return st.one_of(documents, documents, objects.map(json_node), json_values().map(json_node))


def uploads() -> st.SearchStrategy[graphql.ValueNode]:
    """``Upload`` through JSON, always a user error: strings, objects, numbers, lists, null."""
    return st.one_of(
        st.just(nodes.Null),
        st.text(max_size=20).map(nodes.String),
        st.sampled_from(["0", "variables.file", "file.bin"]).map(nodes.String),
        json_values().map(json_node),
    )


def datetimes() -> st.SearchStrategy[graphql.ValueNode]:
    """``DateTime``: valid RFC 3339 times (``Z`` or an offset), years out of range and
    offsets that push year 1 or 9999 past the ends, dates without a time, other text."""
    offsets = st.sampled_from(["Z", "+00:00", "-05:00", "+14:00", "-23:59", "+23:59"])
    valid = st.builds(
        lambda moment, offset: moment.isoformat() + offset,
        st.datetimes(),
        offsets,
    )
    edges = st.sampled_from(
        [
            "0001-01-01T00:00:00+05:00",
            "9999-12-31T23:59:59-05:00",
            "0000-01-01T00:00:00Z",
            "10000-01-01T00:00:00Z",
            "-0001-01-01T00:00:00Z",
            "2024-02-30T00:00:00Z",
            "2024-01-01T24:00:00Z",
            "2024-01-01T00:00:60Z",
            "2024-01-01",
            "2024-01-01T00:00:00",
            "2024-01-01T00:00:00+99:00",
            "1970-01-01T00:00:00.1234567890Z",
        ]
    )
    return st.one_of(
        valid.map(nodes.String),
        edges.map(nodes.String),
        st.text(max_size=30).map(nodes.String),
        st.integers().map(nodes.Int),
    )


def float_arrays() -> st.SearchStrategy[graphql.ValueNode]:
    """``FloatArray`` (an output scalar; registered so any input use is covered): lists of
    numbers, mixed lists, a bare number or string."""
    numbers = st.integers() | st.floats(allow_nan=False, allow_infinity=False)
    return st.one_of(
        st.lists(numbers, max_size=8).map(json_node),
        json_values().map(json_node),
    )


def ids(known: Sequence[str]) -> st.SearchStrategy[graphql.ValueNode]:
    """``ID``: ids the store holds, well-formed global ids of every type with any store id,
    and any text."""
    forged = st.builds(to_global_id, st.sampled_from(sorted(ID_TYPES)), st.text(max_size=12))
    choices = [forged, st.text(max_size=24)]
    if known:
        choices.insert(0, st.sampled_from(list(known)))
    return st.one_of(*choices).map(nodes.String)


def submission_files() -> list[str]:
    """A benchmark submission file of each continuous YCB task (40 objects, 10 % high)."""
    return [
        scaled_truth_csv(task, 1.1, 0.2, objects=40)
        for task in ycb_tasks()
        if task.kind == "continuous"
    ]


@st.composite
def broken_submissions(draw: st.DrawFn) -> str:
    """A submission file (``submission_files``) with one cell replaced, or cut short."""
    lines = draw(st.sampled_from(submission_files())).splitlines()
    row = draw(st.integers(0, len(lines) - 1))
    cells = lines[row].split(",")
    column = draw(st.integers(0, len(cells) - 1))
    cells[column] = draw(
        st.sampled_from(["", "nan", "inf", "-1", "1e400", "0", "ycb", "kg", "g", '"x'])
        | st.text(max_size=8)
        | st.floats().map(repr)
    )
    lines[row] = ",".join(cells)
    if draw(st.booleans()):
        lines = lines[: draw(st.integers(0, len(lines)))]
    return "\n".join(lines) + "\n"


BROKEN_SUBMISSIONS = (
    "",
    "dataset,dataset_id\n",
    "dataset,dataset_id,trial,mean,std,unit,time_s\nycb,011_banana,0,1e400,,kg,\n",
    "dataset,dataset_id,trial,mean,std,unit,time_s\nycb,011_banana,0,nan,-1,kg,0.5\n",
    "dataset,dataset_id,trial,mean,std,unit,time_s\nycb,011_banana,x,0.1,0.1,furlong,inf\n",
    '"\n,,,,,,,,,,,,,,,,\n\x00\n',
)
"""Submission files that must be refused, whole or row by row."""

URLS = ("https://example.org/estimator", "http://127.0.0.1/a", "javascript:alert(1)", "ftp://x")
"""Algorithm URLs of a submission, good and bad."""


def strings(vocabulary: Mapping[str, Sequence[str]]) -> st.SearchStrategy[graphql.ValueNode]:
    """``String``: names the store holds, a group (categories, properties, tasks, ...) as
    likely as any other, submission files, and any text."""
    groups = [st.sampled_from(list(group)) for group in vocabulary.values() if group]
    files = st.sampled_from(submission_files()) | broken_submissions()
    return st.one_of(*groups, files, st.text(max_size=24)).map(nodes.String)


def ints() -> st.SearchStrategy[graphql.ValueNode]:
    """``Int``: small counts (page sizes) and any 32-bit integer."""
    return st.one_of(st.integers(0, 120), st.integers(-(2**31), 2**31 - 1)).map(nodes.Int)


CUSTOM_SCALARS = ("JSONObject", "Upload", "DateTime", "FloatArray")
"""The custom scalars of ``schema.graphql`` (a test checks that this is all of them)."""


def scalar_strategies(
    known_ids: Sequence[str], vocabulary: Mapping[str, Sequence[str]]
) -> dict[str, st.SearchStrategy[graphql.ValueNode]]:
    """The strategy of each custom scalar, and of ``ID``, ``String`` and ``Int`` (so that
    existing objects and names are hit, not only random ones)."""
    return {
        "JSONObject": json_objects(),
        "Upload": uploads(),
        "DateTime": datetimes(),
        "FloatArray": float_arrays(),
        "ID": ids(known_ids),
        "String": strings(vocabulary),
        "Int": ints(),
    }


def register_scalars(known_ids: Sequence[str], vocabulary: Mapping[str, Sequence[str]]) -> None:
    """Register ``scalar_strategies`` with schemathesis (a process-wide registry)."""
    for name, strategy in scalar_strategies(known_ids, vocabulary).items():
        schemathesis.graphql.scalar(name, strategy)


def load_schema(post: Post, config: SchemathesisConfig) -> Any:
    """The served schema, fetched by introspection through ``post`` and loaded by
    schemathesis (``schemathesis.graphql.from_dict``)."""
    status, body = post({"query": get_introspection_query()}, None)
    if status != 200:
        raise RuntimeError(f"introspection answered {status}: {body[:500]!r}")
    return schemathesis.graphql.from_dict(json.loads(body), config=config)


BINDINGS = {
    "task": "tasks",
    "modality": "modalities",
    "algorithm": "urls",
    "csv": "submissions",
    "property": "properties",
    "element": "elements",
    "category": "categories",
    "material": "materials",
    "gripper": "grippers",
    "orderBy": "metrics",
    "username": "users",
    "owner": "users",
    "dataset": "datasets",
    "datasetId": "datasetIds",
    "setupElement": "setupElements",
    "filter.category": "categories",
    "filter.property": "properties",
    "filter.dataset": "datasets",
    "filter.owner": "users",
    "filter.setupElement": "setupElements",
}
"""Arguments (of any field) whose value is, half of the time, a name of a vocabulary group."""

BINDING_PROBABILITY = 0.5


def schemathesis_config(vocabulary: Mapping[str, Sequence[str]]) -> SchemathesisConfig:
    """Schemathesis's configuration: the ``BINDINGS`` of arguments to the vocabulary's groups
    (its dictionaries), and the submission files as one more group."""
    groups = {**vocabulary, "submissions": [*submission_files(), *BROKEN_SUBMISSIONS]}
    return SchemathesisConfig.from_dict(
        {
            "dictionaries": {name: {"values": list(values)} for name, values in groups.items()},
            "parameters": {
                f"*.*.{argument}": {"dictionary": group, "probability": BINDING_PROBABILITY}
                for argument, group in BINDINGS.items()
                if group in groups
            },
        }
    )


ID_QUERY = """{
  objectInstances(first: 50) { edges { node { id
    measurements(first: 5) { edges { node { id setup { id } } } }
    graspProposals(first: 5) { edges { node { id } } } } } }
  setups(first: 20) { edges { node { id } } }
  me { id }
}"""


VOCABULARY: dict[str, tuple[str, frozenset[str]]] = {
    "categories": ("{ categories { name } }", frozenset({"name"})),
    "materials": ("{ materials { name } }", frozenset({"name"})),
    "properties": ("{ properties { name } }", frozenset({"name"})),
    "elements": ("{ properties { elements } }", frozenset({"elements"})),
    "tasks": ("{ benchmarkTasks { name } }", frozenset({"name"})),
    "metrics": ("{ benchmarkTasks { metrics { key } } }", frozenset({"key"})),
    "modalities": ("{ benchmarkTasks { modalities { key } } }", frozenset({"key"})),
    "setupElements": ("{ setups(first: 20) { edges { node { elements { name type } } } } }",
                      frozenset({"name", "type"})),
    "datasets": ("{ objectInstances(first: 50) { edges { node { dataset } } } }",
                 frozenset({"dataset"})),
    "datasetIds": ("{ objectInstances(first: 50) { edges { node { datasetId } } } }",
                   frozenset({"datasetId"})),
    "users": ("{ me { username } }", frozenset({"username"})),
}  # fmt: skip
"""Each group of names the store holds: the query that lists them and the keys holding them."""

EXTRA_WORDS = {"grippers": ["robotiq_2f85"], "urls": list(URLS)}
"""Groups of names no query lists: a gripper, algorithm URLs."""


def _strings(post: Post, query: str, token: str | None, keys: frozenset[str] | None) -> set[str]:
    status, body = post({"query": query}, token)
    answer = json.loads(body) if status == 200 else {}
    if status != 200 or answer.get("errors"):
        raise RuntimeError(f"{query.split()[1]} answered {status}: {body[:500]!r}")
    found: set[str] = set()

    def walk(value: Any, key: str | None) -> None:
        if isinstance(value, dict):
            for child_key, child in value.items():
                walk(child, child_key)
        elif isinstance(value, list):
            for child in value:
                walk(child, key)
        elif isinstance(value, str) and (keys is None or key in keys):
            found.add(value)

    walk(answer["data"], None)
    return found


def collect_ids(post: Post, token: str | None) -> list[str]:
    """The global ids of the objects, measurements, setups, grasp proposals and the user that
    the service answers with (sorted, so that generation does not depend on their order)."""
    return sorted(_strings(post, ID_QUERY, token, frozenset({"id"})))


def collect_vocabulary(post: Post, token: str | None) -> dict[str, list[str]]:
    """The names the service answers with, by group (``VOCABULARY``), each sorted, and the
    ``EXTRA_WORDS``; empty groups are left out."""
    groups = {
        group: sorted(_strings(post, query, token, keys))
        for group, (query, keys) in VOCABULARY.items()
    }
    return {group: names for group, names in {**groups, **EXTRA_WORDS}.items() if names}


@dataclass
class OperationResult:
    """What one operation's generated requests got, in one mode (anonymous or with a token)."""

    label: str
    requests: int = 0
    server_errors: int = 0
    internal_errors: int = 0
    seconds: float = 0.0
    renewed_tokens: int = 0
    outcomes: Counter[str] = field(default_factory=Counter)
    """How many answers were ``data`` without errors (``ok``), or had each first error code."""
    failures: list[str] = field(default_factory=list)
    """The first few failing requests: status, the query and the answer."""

    @property
    def failed(self) -> bool:
        """Whether any request got a 5xx or an ``INTERNAL_SERVER_ERROR``."""
        return bool(self.server_errors or self.internal_errors)


MAX_KEPT_FAILURES = 3


def error_codes(body: bytes) -> list[str]:
    """The ``extensions.code`` of each error of a GraphQL answer (``?`` for an error without
    one, ``not JSON`` for an answer that is not a JSON object)."""
    try:
        answer = json.loads(body)
    except ValueError:
        return ["not JSON"]
    if not isinstance(answer, dict):
        return ["not JSON"]
    errors = answer.get("errors")
    if not isinstance(errors, list):
        return []
    codes = []
    for error in errors:
        extensions = error.get("extensions") if isinstance(error, dict) else None
        code = extensions.get("code") if isinstance(extensions, dict) else None
        codes.append(code if isinstance(code, str) else "?")
    return codes


class Credentials:
    """The bearer token of a run: none (anonymous), or one that ``mint`` renews when a
    generated ``revokeToken`` revoked it (the next request's 401 shows that)."""

    def __init__(self, mint: Mint | None) -> None:
        self.mint = mint
        self.token = mint() if mint else None

    def renew(self) -> None:
        """A new token in place of the revoked one."""
        assert self.mint is not None
        self.token = self.mint()


def with_variables(query: str, schema: graphql.GraphQLSchema) -> dict[str, Any] | None:
    """The request of a one-field ``query`` with the field's arguments sent as variables of
    their declared types instead of literals (a literal and a variable are parsed by different
    code: ``parse_literal`` and ``parse_value``); None when it has no arguments to hoist."""
    try:
        document = graphql.parse(query)
    except graphql.GraphQLError:
        return None
    definition = document.definitions[0]
    if len(document.definitions) != 1 or not isinstance(
        definition, graphql.OperationDefinitionNode
    ):
        return None
    root = schema.get_root_type(definition.operation)
    selection = definition.selection_set.selections[0]
    if root is None or not isinstance(selection, graphql.FieldNode):
        return None
    field_ = root.fields.get(selection.name.value)
    if field_ is None or not selection.arguments:
        return None
    variables: dict[str, Any] = {}
    declarations = []
    arguments = []
    for argument in selection.arguments:
        name = argument.name.value
        declared = field_.args.get(name)
        if declared is None or name in variables:
            return None
        variables[name] = graphql.value_from_ast_untyped(argument.value)
        variable = graphql.VariableNode(name=graphql.NameNode(value=name))
        declarations.append(
            graphql.VariableDefinitionNode(
                variable=variable, type=graphql.parse_type(str(declared.type))
            )
        )
        arguments.append(graphql.ArgumentNode(name=argument.name, value=variable))
    field_node = graphql.FieldNode(
        alias=selection.alias,
        name=selection.name,
        arguments=tuple(arguments),
        directives=selection.directives,
        selection_set=selection.selection_set,
    )
    operation = graphql.OperationDefinitionNode(
        operation=definition.operation,
        name=definition.name,
        variable_definitions=tuple(declarations),
        directives=definition.directives,
        selection_set=graphql.SelectionSetNode(selections=(field_node,)),
    )
    text = graphql.print_ast(graphql.DocumentNode(definitions=(operation,)))
    return {"query": text, "variables": variables}


def probe_operation(
    operation: Any,
    post: Post,
    credentials: Credentials,
    examples: int,
    seed: int,
    modes: Sequence[GenerationMode] = (GenerationMode.POSITIVE, GenerationMode.NEGATIVE),
) -> OperationResult:
    """Send ``examples`` generated requests of each of ``modes`` to one operation, each once
    with its arguments as literals and once as variables (``with_variables``)."""
    result = OperationResult(operation.label)

    def send_one(body: dict[str, Any]) -> None:
        started = time.perf_counter()
        status, answer = post(body, credentials.token)
        if status == 401 and credentials.mint is not None:
            credentials.renew()
            result.renewed_tokens += 1
            status, answer = post(body, credentials.token)
            result.requests += 1
        result.seconds += time.perf_counter() - started
        result.requests += 1
        codes = error_codes(answer)
        result.outcomes[codes[0] if codes else "ok"] += 1
        internal = codes.count(INTERNAL)
        result.internal_errors += internal
        if status >= 500:
            result.server_errors += 1
        if (status >= 500 or internal) and len(result.failures) < MAX_KEPT_FAILURES:
            result.failures.append(f"HTTP {status}\n{json.dumps(body)}\n{answer[:1000]!r}")

    def send(case: Any) -> None:
        send_one({"query": case.body})
        hoisted = with_variables(case.body, operation.schema.client_schema)
        if hoisted is not None:
            send_one(hoisted)

    for mode in modes:
        strategy = operation.as_strategy(generation_mode=mode)
        run = hypothesis.given(case=strategy)(send)
        run = hypothesis.settings(
            max_examples=examples,
            database=None,
            deadline=None,
            phases=[Phase.generate],
            suppress_health_check=list(HealthCheck),
            verbosity=Verbosity.quiet,
        )(run)
        hypothesis.seed(seed)(run)()
    return result


def operations(schema: Any) -> list[Any]:
    """Every query and mutation field of the schema, as schemathesis operations."""
    return [result.ok() for result in schema.get_all_operations()]


class Probe:
    """The generated requests of one service: the ids and names its store holds (found with a
    token of ``mint``'s user), its schema loaded by schemathesis with the configuration that
    binds arguments to those names, the scalar strategies."""

    def __init__(self, post: Post, mint: Mint, load: Callable[[SchemathesisConfig], Any]) -> None:
        self.post = post
        token = mint()
        self.known_ids = collect_ids(post, token)
        self.vocabulary = collect_vocabulary(post, token)
        self.schema = load(schemathesis_config(self.vocabulary))
        self.operations = operations(self.schema)
        register_scalars(self.known_ids, self.vocabulary)

    def run(
        self,
        mint: Mint | None,
        examples: int,
        seed: int = DEFAULT_SEED,
        only: Sequence[str] = (),
        report: Callable[[OperationResult], None] | None = None,
    ) -> list[OperationResult]:
        """Probe every operation (or those whose label is in ``only``), anonymously when
        ``mint`` is None, else with the token it makes; ``report`` gets each operation's result
        as soon as it is done."""
        credentials = Credentials(mint)
        results = []
        for operation in self.operations:
            if only and operation.label not in only:
                continue
            result = probe_operation(operation, self.post, credentials, examples, seed)
            if report is not None:
                report(result)
            results.append(result)
        return results
