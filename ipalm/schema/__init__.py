"""The GraphQL API and the HTTP app (strawberry on Starlette): the GraphQL-service issue."""
