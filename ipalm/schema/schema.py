"""The strawberry schema with its limits (depth, aliases, tokens)."""

from __future__ import annotations

import strawberry
from graphql import GraphQLError
from strawberry.extensions import (
    AddValidationRules,
    MaxAliasesLimiter,
    MaxTokensLimiter,
    ParserCache,
    QueryDepthLimiter,
    ValidationCache,
)
from strawberry.schema.config import StrawberryConfig
from strawberry.types import ExecutionContext

from ipalm.schema.fastpath import FastExecutionContext
from ipalm.schema.mutations import Mutation
from ipalm.schema.queries import Query
from ipalm.schema.scalars import SCALARS
from ipalm.schema.settings import Settings
from ipalm.schema.types import CategoricalEstimate, ContinuousEstimate


class IpalmSchema(strawberry.Schema):
    """The schema; errors are logged where they are formatted (``errors.format_error``)."""

    def process_errors(
        self, errors: list[GraphQLError], execution_context: ExecutionContext | None = None
    ) -> None:
        """Log nothing here: expected errors are the client's, unexpected ones are logged
        with their id when the response is formatted."""


def build_schema(settings: Settings | None = None) -> strawberry.Schema:
    """The GraphQL schema, with the query limits of ``settings``."""
    settings = settings or Settings()
    rules = [
        *QueryDepthLimiter(max_depth=settings.max_query_depth).validation_rules,
        *MaxAliasesLimiter(max_alias_count=settings.max_aliases).validation_rules,
    ]
    return IpalmSchema(
        query=Query,
        mutation=Mutation,
        types=[ContinuousEstimate, CategoricalEstimate],
        extensions=[
            lambda: MaxTokensLimiter(max_token_count=settings.max_tokens),
            lambda: AddValidationRules(rules),
            # Parsing and validation are cached per query text (module-level LRU caches);
            # the token limit is checked before the cache, the rules are the same classes in
            # every request, so that the validation cache can hit.
            lambda: ParserCache(maxsize=512),
            lambda: ValidationCache(maxsize=512),
        ],
        config=StrawberryConfig(auto_camel_case=True, scalar_map=SCALARS),
        execution_context_class=FastExecutionContext,
    )


def schema_sdl() -> str:
    """The schema in GraphQL SDL, as ``ipalm schema`` prints it and ``schema.graphql`` holds."""
    return build_schema().as_str() + "\n"
