"""What a GraphQL request may cost: a static estimate before execution, and a meter of the
samples it returns while it runs.

**The estimate** (:func:`estimate_cost`) counts the objects a query can make the server
resolve: every selected field costs 1 for each time it can be reached, and a field that
returns a list multiplies what is selected under it by its length: its ``first`` argument (a
literal, a variable, or the argument's default), at most the store's page limit, or, for a
list without paging, its assumed length (``UNPAGED_LISTS``); a connection's page costs
``CONNECTION_WEIGHT`` (a store call). Aliases and fragments are expanded (an aliased field is
counted once per alias, a fragment once per spread). Fields whose size is the data's rather
than the schema's count more: a raw series (``FloatArray``) ``SERIES_WEIGHT``, a free-form
JSON object ``JSON_WEIGHT``. The probe's
``{categories{instances(first:500){edges{node{measurements(first:500){totalCount}}}}}}``
estimates 100 x 500 x 500 totals: about 50 million, where a page of 50 measurements with their
estimates and labels is a few thousand.

**The meter** (:class:`SampleMeter`) counts the samples of the series a request actually
returns, each charged as its resolver produces it, against a budget of samples: a stored
series of a million samples requested under 30 aliases stops at the budget with
``QUERY_TOO_COSTLY`` instead of building half a gigabyte of JSON.

Budgets (:class:`Budget`) are lower for anonymous requests than for signed-in ones
(``docs/api.md`` states them).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from graphql import (
    DocumentNode,
    FieldNode,
    FragmentDefinitionNode,
    FragmentSpreadNode,
    GraphQLField,
    GraphQLInterfaceType,
    GraphQLList,
    GraphQLNamedType,
    GraphQLNonNull,
    GraphQLObjectType,
    GraphQLOutputType,
    GraphQLScalarType,
    GraphQLSchema,
    GraphQLUnionType,
    InlineFragmentNode,
    IntValueNode,
    OperationDefinitionNode,
    SelectionSetNode,
    VariableNode,
)

from ipalm.graph.errors import IpalmError
from ipalm.graph.paging import MAX_PAGE_SIZE, check_page_size

#: The assumed length of a list without a ``first`` argument, by ``Type.field`` (the seeded
#: graph has 140 categories and 21 materials; a 2022 classifier output has 36 labels, a
#: document a few estimates, sensor outputs and setup elements), and of any other such list.
UNPAGED_LISTS = {
    "Query.categories": 200,
    "Query.materials": 50,
    "Query.properties": 20,
    "CategoricalEstimate.probabilities": 100,
    "Prior.probabilities": 200,
    "Query.sensorModel": 3,
    "SensorModel.labels": 200,
    "SensorModel.columns": 200,
    "ConfusionColumn.probabilities": 200,
    "GoalGain.outcomes": 3,
}
UNPAGED_LIST = 10
#: What one raw series, one free-form JSON object and one page of a connection (a store
#: call) count in the estimate.
SERIES_WEIGHT = 100
JSON_WEIGHT = 10
CONNECTION_WEIGHT = 10
#: Estimates above this, and every query that selects a raw series, run in a worker thread
#: under the time limit; cheaper ones run on the event loop.
INLINE_MAX = 5_000


class QueryTooCostly(IpalmError):
    """A request's estimated or metered cost is over its budget."""

    code = "QUERY_TOO_COSTLY"


@dataclass(frozen=True)
class Budget:
    """What one request may cost: ``nodes`` of the static estimate, ``samples`` of series."""

    nodes: int
    samples: int


ANONYMOUS = Budget(nodes=250_000, samples=1_000_000)
SIGNED_IN = Budget(nodes=1_000_000, samples=5_000_000)


def budget_for(signed_in: bool) -> Budget:
    """The budget of an anonymous or a signed-in request."""
    return SIGNED_IN if signed_in else ANONYMOUS


class SampleMeter:
    """The samples of series one request has returned so far, against its budget."""

    def __init__(self, budget: int) -> None:
        self.budget = budget
        self.used = 0

    def charge(self, samples: int) -> None:
        """Count ``samples`` more; QueryTooCostly once the total passes the budget."""
        self.used += samples
        if self.used > self.budget:
            raise QueryTooCostly(
                f"the query returns more than {self.budget:,} series samples (its budget):"
                " ask for fewer measurements per page, or fetch large series one at a time"
            )


def _named(type_: GraphQLOutputType) -> tuple[GraphQLNamedType, bool]:
    """The named type under list and non-null wrappers, and whether a list wraps it."""
    is_list = False
    while isinstance(type_, GraphQLNonNull | GraphQLList):
        is_list = is_list or isinstance(type_, GraphQLList)
        type_ = type_.of_type
    return type_, is_list


def _page_size(node: FieldNode, field: GraphQLField, variables: Mapping[str, Any]) -> int | None:
    """The field's ``first`` (literal, variable or default); None without one. A value out
    of range is a DocumentError naming ``first``, as the field itself would raise."""
    if "first" not in field.args:
        return None
    value: Any = field.args["first"].default_value
    for arg in node.arguments or ():
        if arg.name.value != "first":
            continue
        if isinstance(arg.value, IntValueNode):
            value = int(arg.value.value)
        elif isinstance(arg.value, VariableNode):
            value = variables.get(arg.value.name.value, value)
    if value is None:
        return MAX_PAGE_SIZE
    check_page_size(value)
    return int(value)


class _Estimator:
    def __init__(
        self,
        schema: GraphQLSchema,
        fragments: Mapping[str, FragmentDefinitionNode],
        variables: Mapping[str, Any],
    ) -> None:
        self.schema = schema
        self.fragments = fragments
        self.variables = variables
        self.series = 0

    def selection(
        self,
        selection_set: SelectionSetNode | None,
        parent: GraphQLNamedType,
        seen: frozenset[str],
        page: int | None = None,
    ) -> int:
        """The cost of resolving ``selection_set`` once on an object of type ``parent``;
        ``page`` is the length of the lists directly in it (a connection's edges and nodes)."""
        if selection_set is None:
            return 0
        total = 0
        for node in selection_set.selections:
            if isinstance(node, FieldNode):
                total += self.field(node, parent, seen, page)
            elif isinstance(node, InlineFragmentNode):
                on = (
                    self.schema.get_type(node.type_condition.name.value)
                    if node.type_condition
                    else parent
                )
                total += self.selection(node.selection_set, on or parent, seen, page)
            elif isinstance(node, FragmentSpreadNode):
                name = node.name.value
                fragment = self.fragments.get(name)
                if fragment is None or name in seen:  # validation reports both
                    continue
                on = self.schema.get_type(fragment.type_condition.name.value) or parent
                total += self.selection(fragment.selection_set, on, seen | {name}, page)
        return total

    def field(
        self, node: FieldNode, parent: GraphQLNamedType, seen: frozenset[str], page: int | None
    ) -> int:
        """One field's cost, what is selected under it included (``page``: the length of a
        list field without paging of its own, as in a connection)."""
        if not isinstance(parent, GraphQLObjectType | GraphQLInterfaceType):
            # a union: its members' fields come through fragments
            return 1 if isinstance(parent, GraphQLUnionType) else 0
        definition = parent.fields.get(node.name.value)
        if definition is None:  # __typename and friends, or a field validation refuses
            return 1
        named, is_list = _named(definition.type)
        if isinstance(named, GraphQLScalarType):
            if named.name == "FloatArray":
                self.series += 1
                return SERIES_WEIGHT
            if named.name == "JSONObject":
                return JSON_WEIGHT
            return 1
        first = _page_size(node, definition, self.variables)
        own = 1 if first is None else CONNECTION_WEIGHT
        if not is_list:
            # a connection: its page size is the length of the lists in it
            return own + self.selection(node.selection_set, named, seen, first)
        if first is None:
            first = page
        if first is None:
            first = UNPAGED_LISTS.get(f"{parent.name}.{node.name.value}", UNPAGED_LIST)
        return own + first * self.selection(node.selection_set, named, seen)


@dataclass(frozen=True)
class CostEstimate:
    """An operation's estimated cost, and how many raw series fields it selects."""

    nodes: int
    series: int


def estimate(
    schema: GraphQLSchema,
    document: DocumentNode,
    operation_name: str | None,
    variables: Mapping[str, Any] | None,
) -> CostEstimate:
    """The estimated number of objects the operation resolves (see the module docstring),
    and the series fields it selects; zero when the document names no such operation
    (validation then reports it). DocumentError for a page size out of range."""
    fragments = {
        d.name.value: d for d in document.definitions if isinstance(d, FragmentDefinitionNode)
    }
    operations = [d for d in document.definitions if isinstance(d, OperationDefinitionNode)]
    if operation_name is not None:
        operations = [o for o in operations if o.name and o.name.value == operation_name]
    if len(operations) != 1:
        return CostEstimate(0, 0)
    operation = operations[0]
    root = schema.get_root_type(operation.operation)
    if root is None:
        return CostEstimate(0, 0)
    estimator = _Estimator(schema, fragments, variables or {})
    nodes = estimator.selection(operation.selection_set, root, frozenset())
    return CostEstimate(nodes, estimator.series)


def estimate_cost(
    schema: GraphQLSchema,
    document: DocumentNode,
    operation_name: str | None,
    variables: Mapping[str, Any] | None,
) -> int:
    """:func:`estimate`'s number of objects."""
    return estimate(schema, document, operation_name, variables).nodes
