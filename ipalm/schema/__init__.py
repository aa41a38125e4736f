"""The GraphQL API and the HTTP app (strawberry on Starlette): built in the GraphQL-service issue."""
