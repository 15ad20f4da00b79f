"""Web pages of the server (``/ui``): HTML rendered on the server, charts as SVG.

Include :data:`router` in the FastAPI app; it reads ``app.state.engine`` and
``app.state.registry`` like the JSON routes do.
"""

from server.ui.pages import router

__all__ = ["router"]
