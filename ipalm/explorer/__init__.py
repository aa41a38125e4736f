"""The explorer: server-rendered web pages to browse objects, measurements, priors and docs.

``explorer_routes()`` returns the Starlette routes the app mounts at ``/``.
"""

from ipalm.explorer.routes import explorer_routes

__all__ = ["explorer_routes"]
