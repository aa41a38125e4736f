"""The explorer: server-rendered web pages to browse objects, measurements, priors and docs.

``explorer_routes()`` returns the Starlette routes the app mounts at ``/``; ``page_not_found``
is the app's handler of unmatched paths.
"""

from ipalm.explorer.routes import explorer_routes, page_not_found

__all__ = ["explorer_routes", "page_not_found"]
