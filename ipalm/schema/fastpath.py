"""Synchronous completion of a query's prefetched subtrees, without graphql-core per field.

The root resolvers fetch whole records in a bounded number of batched store calls; below them
every field is a plain attribute or a small synchronous method of the record's type. For such
a subtree graphql-core still builds a resolve info, runs strawberry's resolver wrapper and
completes each value with a chain of checks: about 17 µs per field. ``FastExecutionContext``
compiles each (object type, selection) of the request once into a plan of direct attribute
reads and resolver calls and completes the subtree in one synchronous pass.

A field is completed this way only if graphql-core would do exactly the same: a basic field
(an attribute) or a synchronous resolver taking at most ``info`` (of which resolvers read only
``info.context``), no arguments, no field extensions or permission classes, no ``@defer``. Any
other field sends its whole subtree to graphql-core; so does any exception or null where the
schema forbids one while the plan runs (graphql-core completes the subtree again, reporting the
error with its path as always). The series-sample meter is restored before that second pass,
so a sample is never counted twice.
"""

from __future__ import annotations

import inspect
import keyword
import math
import operator
import threading
from collections import OrderedDict
from collections.abc import Callable
from contextvars import ContextVar
from typing import Any

from graphql import (
    GraphQLAbstractType,
    GraphQLField,
    GraphQLLeafType,
    GraphQLObjectType,
    GraphQLOutputType,
    GraphQLResolveInfo,
    SelectionSetNode,
    VariableNode,
    is_abstract_type,
    is_leaf_type,
    is_list_type,
    is_non_null_type,
    is_object_type,
    specified_scalar_types,
)
from graphql.execution.collect_fields import FieldDetailsList
from graphql.pyutils import Path, Undefined
from strawberry.schema.schema import StrawberryGraphQLCoreExecutionContext
from strawberry.schema.schema_converter import GraphQLCoreConverter
from strawberry.types.base import StrawberryObjectDefinition
from strawberry.types.cast import get_strawberry_type_cast
from strawberry.types.field import StrawberryField

Completer = Callable[[Any], Any]
Getter = Callable[[Any], Any]


class _Fallback(Exception):
    """The subtree is left to graphql-core."""


class _NotCompilable(_Fallback):
    """A selection found, while completing, to need graphql-core: its plan is dropped."""


class _ResolverInfo:
    """What resolvers receive as ``info`` on the fast path: the request's context alone."""

    __slots__ = ("context",)

    def __init__(self, context: Any) -> None:
        self.context = context


#: The ``info`` of the request whose plan is running (plans are shared between requests).
_CURRENT_INFO: ContextVar[_ResolverInfo] = ContextVar("ipalm_fastpath_info")


class _ObjectPlan:
    """How to complete one object type under one selection: its fields, in response order.

    ``complete`` is one function generated from the fields: it reads every field and builds
    the response object without a loop or a call per plain leaf (a page of 50 measurements
    completes about 3,400 fields; a call per field was most of their cost). It returns the
    response object of a source, raising _Fallback (or any error) to give up, and evaluates
    the fields in order as graphql-core would.
    """

    __slots__ = ("complete", "is_type_of")

    def __init__(self, type_: GraphQLObjectType, fields: list[_FieldPlan]) -> None:
        self.is_type_of = type_.is_type_of
        self.complete: Callable[[Any], dict[str, Any]] = self._generate(fields)

    def _generate(self, fields: list[_FieldPlan]) -> Callable[[Any], dict[str, Any]]:
        # Only names made here and the schema's Python attribute names (identifiers, checked
        # by _FieldPlan) go into the code; response keys and callables are bound as values.
        env: dict[str, Any] = {"_Fallback": _Fallback, "is_type_of": self.is_type_of}
        lines = ["def complete(source):"]
        if self.is_type_of is not None:
            # strawberry's is_type_of reads only the object, never the resolve info
            lines.append("    if not is_type_of(source, None): raise _Fallback")
        for i, field in enumerate(fields):
            env[f"k{i}"], env[f"g{i}"], env[f"c{i}"] = field.key, field.get, field.complete
            read = f"source.{field.attribute}" if field.attribute else f"g{i}(source)"
            if field.complete is _identity:
                lines.append(f"    v{i} = {read}")
            elif field.exact is not None:
                env[f"t{i}"] = field.exact
                lines.append(f"    v{i} = {read}")
                lines.append(f"    if type(v{i}) is not t{i}: v{i} = c{i}(v{i})")
            else:
                lines.append(f"    v{i} = c{i}({read})")
        lines.append("    return {" + ", ".join(f"k{i}: v{i}" for i in range(len(fields))) + "}")
        exec("\n".join(lines), env)
        complete: Callable[[Any], dict[str, Any]] = env["complete"]
        return complete


class _FieldPlan:
    """One field of an object plan: its response key, how to read it from the source (an
    attribute name, or a getter) and to complete its value; ``exact``: the Python type a
    value passes unchanged as (String, ID, Boolean), checked inline."""

    __slots__ = ("attribute", "complete", "exact", "get", "key")

    def __init__(
        self,
        key: str,
        get: Getter,
        complete: Completer,
        attribute: str | None = None,
        exact: type | None = None,
    ) -> None:
        self.key, self.get, self.complete, self.exact = key, get, complete, exact
        usable = attribute is not None and attribute.isidentifier()
        self.attribute = attribute if usable and not keyword.iskeyword(attribute or "") else None


def _leaf_completer(type_: GraphQLLeafType, nullable: bool) -> Completer:
    """Completion of a scalar or enum value: the built-in scalars' plain values pass as they
    are (what their coercion would return), the rest go through the type's coercion."""
    coerce = type_.coerce_output_value
    exact = _exact_entry(type_)

    def leaf(value: Any) -> Any:
        if exact is not None and type(value) is exact[0] and exact[1](value):
            return value
        if value is None:
            if nullable:
                return None
            raise _Fallback
        if isinstance(value, Exception):
            raise _Fallback
        coerced = coerce(value)
        if coerced is None or coerced is Undefined:
            raise _Fallback
        return coerced

    return leaf


def _always(_value: Any) -> bool:
    return True


#: Per built-in scalar: the Python type its coercion returns unchanged, and when.
_EXACT: dict[str, tuple[type, Callable[[Any], bool]]] = {
    "String": (str, _always),
    "ID": (str, _always),
    "Boolean": (bool, _always),
    "Float": (float, math.isfinite),
    "Int": (int, lambda v: -(2**31) <= v < 2**31),
}


def _exact_entry(type_: GraphQLLeafType) -> tuple[type, Callable[[Any], bool]] | None:
    """The ``_EXACT`` entry of a built-in scalar (None for any other leaf type)."""
    return _EXACT.get(type_.name) if type_ is specified_scalar_types.get(type_.name) else None


def _exact_type(type_: GraphQLOutputType) -> type | None:
    """The Python type whose values a field of ``type_`` returns unchanged, when its check is
    the type alone (String, ID and Boolean, nullable or not); else None."""
    named = type_.of_type if is_non_null_type(type_) else type_
    exact = _exact_entry(named) if is_leaf_type(named) else None
    return exact[0] if exact is not None and exact[1] is _always else None


def _typename(name: str) -> Getter:
    return lambda _source: name


def _identity(value: Any) -> Any:
    return value


#: Plans shared by requests of the same query text, by (schema, type, field nodes); the nodes
#: are kept with their plan, so that their ids are not reused while it is cached.
_SHARED_PLANS: OrderedDict[tuple[int, str, tuple[int, ...]], tuple[Any, _ObjectPlan | None]]
_SHARED_PLANS = OrderedDict()
_SHARED_PLANS_MAX = 2048
_SHARED_LOCK = threading.Lock()


def _depends_on_variables(selection_sets: list[SelectionSetNode]) -> bool:
    """Whether an ``@include`` or ``@skip`` in these selections reads a variable (then which
    fields are selected, so the plans, may differ between requests of one query text)."""
    stack = list(selection_sets)
    while stack:
        for selection in stack.pop().selections:
            for directive in selection.directives or ():
                if any(isinstance(a.value, VariableNode) for a in directive.arguments or ()):
                    return True
            if getattr(selection, "selection_set", None) is not None:
                stack.append(selection.selection_set)  # type: ignore[attr-defined]
    return False


class FastExecutionContext(StrawberryGraphQLCoreExecutionContext):
    """strawberry's execution context, completing fully synchronous subtrees by plans."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._plans: dict[tuple[int, str, tuple[int, ...]], tuple[Any, _ObjectPlan | None]]
        self._plans = {}
        self._info = _ResolverInfo(self.context_value)
        sets = [self.operation.selection_set]
        sets += [f.selection_set for f in self.fragment_definitions.values()]
        self._shared = not _depends_on_variables(sets)

    def complete_object_value(
        self,
        return_type: GraphQLObjectType,
        field_details_list: FieldDetailsList,
        info: GraphQLResolveInfo[Any],
        path: Path,
        result: Any,
        position_context: Any,
    ) -> Any:
        """The object completed by its plan when it has one, else by graphql-core."""
        key = (id(self.schema), return_type.name, tuple(id(d.node) for d in field_details_list))
        plan = self._plan(key, return_type, field_details_list)
        if plan is not None:
            meter = getattr(self.context_value, "samples", None)
            used = meter.used if meter is not None else 0
            token = _CURRENT_INFO.set(self._info)
            try:
                return plan.complete(result)
            except Exception as exc:  # graphql-core completes it again and reports the error
                if meter is not None:
                    meter.used = used
                if isinstance(exc, _NotCompilable):
                    self._store(key, field_details_list, None)
            finally:
                _CURRENT_INFO.reset(token)
        return super().complete_object_value(
            return_type, field_details_list, info, path, result, position_context
        )

    def _plan(
        self,
        key: tuple[int, str, tuple[int, ...]],
        type_: GraphQLObjectType,
        field_details_list: FieldDetailsList,
    ) -> _ObjectPlan | None:
        """The plan of ``type_`` under these field nodes, compiled once per query text (or
        per request, when variables decide which fields are selected); None when some field
        below needs graphql-core."""
        cached = self._plans.get(key)
        if cached is None and self._shared:
            with _SHARED_LOCK:
                cached = _SHARED_PLANS.get(key)
                if cached is not None:
                    _SHARED_PLANS.move_to_end(key)
        if cached is not None:
            return cached[1]
        try:
            plan: _ObjectPlan | None = self._compile_object(type_, field_details_list)
        except _Fallback:
            plan = None
        self._store(key, field_details_list, plan)
        return plan

    def _store(
        self,
        key: tuple[int, str, tuple[int, ...]],
        field_details_list: FieldDetailsList,
        plan: _ObjectPlan | None,
    ) -> None:
        """Remember a plan (or that there is none) for this request and, when plans are
        shared, for later requests of the same query text."""
        kept = (self.schema, [d.node for d in field_details_list])
        self._plans[key] = (kept, plan)
        if self._shared:
            with _SHARED_LOCK:
                _SHARED_PLANS[key] = (kept, plan)
                _SHARED_PLANS.move_to_end(key)
                while len(_SHARED_PLANS) > _SHARED_PLANS_MAX:
                    _SHARED_PLANS.popitem(last=False)

    def _compile_object(
        self, type_: GraphQLObjectType, field_details_list: FieldDetailsList
    ) -> _ObjectPlan:
        grouped, new_defer_usages, _ = self.collect_subfields(type_, field_details_list)
        if new_defer_usages:
            raise _Fallback
        fields: list[_FieldPlan] = []
        for response_key, details in grouped.items():
            node = details[0].node
            name = node.name.value
            if name == "__typename":
                fields.append(_FieldPlan(response_key, _typename(type_.name), _identity))
                continue
            field_def = type_.fields.get(name)
            if field_def is None or node.arguments or any(d.node.arguments for d in details):
                raise _Fallback
            getter, attribute = self._getter(field_def)
            complete = self._completer(field_def.type, details)
            fields.append(
                _FieldPlan(response_key, getter, complete, attribute, _exact_type(field_def.type))
            )
        return _ObjectPlan(type_, fields)

    def _getter(self, field_def: GraphQLField) -> tuple[Getter, str | None]:
        """How to read the field's value from its parent, as strawberry would, and the
        attribute it reads (None when a resolver computes it)."""
        field = (field_def.extensions or {}).get(GraphQLCoreConverter.DEFINITION_BACKREF)
        if not isinstance(field, StrawberryField) or field.extensions or field_def.args:
            raise _Fallback
        if field.base_resolver is None:
            if field.default_resolver is not getattr:
                raise _Fallback
            return operator.attrgetter(field.python_name), field.python_name
        resolver = field.base_resolver
        if (
            resolver.is_async
            or resolver.arguments
            or resolver.root_parameter is not None
            or resolver.self_parameter is None
        ):
            raise _Fallback
        func = resolver.wrapped_func
        if not callable(func):
            raise _Fallback
        if resolver.info_parameter is None:
            return func, None
        name = resolver.info_parameter.name
        current = _CURRENT_INFO.get
        if list(inspect.signature(func).parameters)[1:2] == [name]:
            return (lambda source: func(source, current())), None
        return (lambda source: func(source, **{name: current()})), None

    def _completer(
        self, type_: GraphQLOutputType, details: FieldDetailsList, nullable: bool = True
    ) -> Completer:
        """How to complete a value of ``type_``, as graphql-core's ``complete_value`` (a
        null where ``nullable`` is False gives up)."""
        if is_non_null_type(type_):
            return self._completer(type_.of_type, details, nullable=False)
        if is_list_type(type_):
            item = self._completer(type_.of_type, details)

            def items(value: Any) -> Any:
                if type(value) is list or type(value) is tuple:
                    return [item(v) for v in value]
                if value is None and nullable:
                    return None
                raise _Fallback

            return items
        if is_leaf_type(type_):
            return _leaf_completer(type_, nullable)
        if is_abstract_type(type_):
            return self._abstract_completer(type_, details, nullable)
        if not is_object_type(type_):
            raise _Fallback
        complete = self._compile_object(type_, details).complete
        if not nullable:
            return complete

        def obj(value: Any) -> Any:
            return None if value is None else complete(value)

        return obj

    def _abstract_completer(
        self, type_: GraphQLAbstractType, details: FieldDetailsList, nullable: bool
    ) -> Completer:
        """Completion of an interface or union value by the object type it is an instance
        of (as strawberry resolves it for types that are neither generic nor cast)."""
        plans: dict[type, _ObjectPlan | None] = {}
        schema = self.schema

        def plan_of(cls: type) -> _ObjectPlan | None:
            definition = getattr(cls, "__strawberry_definition__", None)
            if not isinstance(definition, StrawberryObjectDefinition) or (
                definition.is_graphql_generic
            ):
                return None
            runtime = schema.get_type(definition.name)
            if not isinstance(runtime, GraphQLObjectType) or not schema.is_sub_type(type_, runtime):
                return None
            try:
                return self._compile_object(runtime, details)
            except _Fallback:
                return None

        def abstract(value: Any) -> Any:
            if value is None:
                if nullable:
                    return None
                raise _Fallback
            if get_strawberry_type_cast(value) is not None:
                raise _Fallback
            cls = type(value)
            if cls not in plans:
                plans[cls] = plan_of(cls)
            plan = plans[cls]
            if plan is None:
                raise _NotCompilable
            return plan.complete(value)

        return abstract
