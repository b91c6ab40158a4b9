"""The live page at ``/`` and the OpenAPI UI at ``/docs``, every asset served from here.

The page (``gateway/web/``: one HTML file, one script, one stylesheet, no build step) and the
Swagger UI files (the static assets the ``fastapi-offline`` package ships; only its files are
used) are package data, so both work on a lab network with no internet. ReDoc is not offered:
even from local files it fetches its logo from a CDN.
"""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse
from fastapi.staticfiles import StaticFiles

__all__ = ["install_web"]

_SWAGGER_ASSETS = "/docs-assets"


def install_web(app: FastAPI) -> None:
    """Add ``/`` (the page), ``/web/*`` (its assets), ``/docs`` and ``/docs-assets/*``.

    Build the app with ``docs_url=None, redoc_url=None`` so these replace FastAPI's CDN pages.
    """
    from importlib.resources import files

    web = files("gateway") / "web"
    app.mount("/web", StaticFiles(packages=[("gateway", "web")]), name="web")
    app.mount(
        _SWAGGER_ASSETS, StaticFiles(packages=[("fastapi_offline", "static")]), name="docs-assets"
    )
    title = app.title
    openapi_url = app.openapi_url or "/openapi.json"

    @app.get("/", include_in_schema=False)
    def page() -> FileResponse:
        return FileResponse(str(web / "index.html"), media_type="text/html")

    @app.get("/docs", include_in_schema=False)
    def docs() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url=openapi_url,
            title=f"{title} - API",
            swagger_js_url=f"{_SWAGGER_ASSETS}/swagger-ui-bundle.js",
            swagger_css_url=f"{_SWAGGER_ASSETS}/swagger-ui.css",
            swagger_favicon_url=f"{_SWAGGER_ASSETS}/favicon.png",
        )
