"""The GraphiQL playground's page: the vendored GraphiQL with ipalm's example and headers.

``static/graphiql/index.html`` is the page; its one inline script reads a JSON block the
server writes per request (``page``): a commented example query (a prior, a belief of one
stored object, a page of measurements, who the token belongs to) and an ``Authorization``
header template whose placeholder the page never sends.
"""

from __future__ import annotations

import json
from importlib import resources

#: Where ``page`` writes the JSON block in ``index.html``.
MARKER = "<!-- ipalm:config -->"
#: The header template's stand-in for a token; the page drops a header that still holds it.
PLACEHOLDER = "<paste your token here>"
#: The header template of the headers editor.
HEADERS = json.dumps({"Authorization": f"Bearer {PLACEHOLDER}"}, indent=2)
#: The object whose belief the example reads, when the store has it (the YCB banana).
EXAMPLE_OBJECT = ("ycb", "011_banana")


def template() -> str:
    """The playground's page as shipped, with the marker of the JSON block."""
    return resources.files("ipalm.schema").joinpath("static/graphiql/index.html").read_text("utf-8")


def example_query(object_id: str | None) -> str:
    """The playground's first query: a prior, a belief of ``object_id`` (left out without
    one), the newest measurements and ``me``, each with a comment saying what it is."""
    belief = (
        "  # What is believed about one object (the YCB banana): its category's prior\n"
        "  # updated with its own measurements. Any id a page shows works here.\n"
        f'  belief(objectInstance: "{object_id}", property: "mass") {{\n'
        "    median unit measurementCount\n"
        "  }\n"
        if object_id
        else "  # belief(objectInstance: ID, property: ...) reads one object's belief.\n"
    )
    return (
        "# Welcome to ipalm's GraphQL playground. Press the run button (or Ctrl-Enter).\n"
        "# Reading needs no token. Writing needs one: put it in the Headers tab below,\n"
        '# replacing the placeholder in {"Authorization": "Bearer ..."}; /get-started\n'
        "# says how to register and get a token. The Docs button lists every field.\n"
        # anonymous: GraphiQL would otherwise keep sending the name with a query typed over it
        "{\n"
        "  # A category's prior: what a new mug probably weighs.\n"
        '  prior(category: "mug", property: "mass") {\n'
        "    median unit instanceCount quantiles { p value }\n"
        "  }\n"
        f"{belief}"
        "  # A page of measurements, newest first (pass `after: endCursor` for the next).\n"
        "  measurements(first: 5, sort: CREATED_DESC) {\n"
        "    totalCount\n"
        "    pageInfo { hasNextPage endCursor }\n"
        "    edges { node { id objectInstance { commonName } estimates { property { name } } } }\n"
        "  }\n"
        "  # Who the token in the headers belongs to (null without one).\n"
        "  me { username organization }\n"
        "}\n"
    )


def page(html: str, object_id: str | None) -> str:
    """The playground's page ``html`` with its JSON block for ``object_id``'s example."""
    config = {"defaultQuery": example_query(object_id), "headers": HEADERS}
    config["placeholder"] = PLACEHOLDER
    text = json.dumps(config).replace("<", "\\u003c").replace(">", "\\u003e")
    text = text.replace("&", "\\u0026")
    block = f'<script type="application/json" id="ipalm-playground">{text}</script>'
    return html.replace(MARKER, block, 1)
