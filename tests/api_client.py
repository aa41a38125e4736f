"""A small GraphQL client over the real ASGI app, for the API tests."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from starlette.testclient import TestClient

from ipalm.graph.store import GraphStore
from ipalm.schema import auth


@dataclass
class Api:
    """The app under test and its store."""

    client: TestClient
    store: GraphStore

    def post(
        self,
        query: str,
        variables: dict[str, Any] | None = None,
        token: str | None = None,
        files: dict[str, tuple[str, bytes]] | None = None,
    ) -> tuple[int, dict[str, Any]]:
        """POST a GraphQL request; ``files`` maps variable paths to (name, bytes) (multipart)."""
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        operations = {"query": query, "variables": variables or {}}
        if files:
            mapping = {str(i): [path] for i, path in enumerate(files)}
            parts = {
                str(i): (name, data, "application/octet-stream")
                for i, (name, data) in enumerate(files.values())
            }
            response = self.client.post(
                "/graphql",
                headers={**headers, "GraphQL-Require-Preflight": "1"},
                data={"operations": json.dumps(operations), "map": json.dumps(mapping)},
                files=parts,
            )
        else:
            response = self.client.post("/graphql", headers=headers, json=operations)
        return response.status_code, response.json()

    def gql(
        self,
        query: str,
        variables: dict[str, Any] | None = None,
        token: str | None = None,
        files: dict[str, tuple[str, bytes]] | None = None,
    ) -> dict[str, Any]:
        """The data of a request that must succeed."""
        status, body = self.post(query, variables, token, files)
        assert status == 200 and "errors" not in body, body
        data: dict[str, Any] = body["data"]
        return data

    def error(
        self,
        query: str,
        variables: dict[str, Any] | None = None,
        token: str | None = None,
        files: dict[str, tuple[str, bytes]] | None = None,
    ) -> dict[str, Any]:
        """The first error of a request that must fail (never with a 500)."""
        status, body = self.post(query, variables, token, files)
        assert status < 500, body
        assert body.get("errors"), body
        first: dict[str, Any] = body["errors"][0]
        return first

    def user(self, username: str, admin: bool = False, password: str = "a long passphrase") -> str:
        """Create a user in the store and return a fresh token of theirs."""
        self.store.create_user(
            username, f"{username}@example.org", "Lab", auth.hash_password(password), is_admin=admin
        )
        token = auth.new_token()
        self.store.create_token(username, auth.token_hash(token), "test")
        return token


UPLOAD = """
mutation Upload($document: JSONObject!, $files: [FileInput!]) {
  uploadMeasurement(document: $document, files: $files) {
    accepted created uploadId warnings
    measurement { id uploadId image { url sha256 mediaType } }
  }
}
"""
