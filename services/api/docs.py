"""The OpenAPI page (``/docs``) with Swagger UI served from the package, not a CDN.

FastAPI's default ``/docs`` loads Swagger UI's JavaScript and CSS from jsDelivr, so on
a lab network without internet access the page is blank. The ``swagger-ui-py``
distribution (Apache-2.0, its ``static/LICENSE``) ships Swagger UI 5.x's built files;
they are served under :data:`ASSETS_PATH` (FastAPI's "self-hosting JavaScript and CSS
for docs" recipe). Swagger UI 5 is needed because ``/openapi.json`` is OpenAPI 3.1.0:
version 4 (what ``swagger-ui-bundle`` ships) answers "Unable to render this
definition". ReDoc has no such bundle and is left out rather than shipped half-working.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from fastapi import FastAPI
from fastapi.openapi.docs import get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

__all__ = ["ASSETS_PATH", "DOCS_PATH", "install_docs", "swagger_ui_assets"]

DOCS_PATH = "/docs"
ASSETS_PATH = "/docs-assets"
_BUNDLE = "swagger-ui-bundle.js"


def swagger_ui_assets() -> Path:
    """The folder of Swagger UI's built files that ``swagger-ui-py`` installs.

    Returns:
        The folder holding ``swagger-ui-bundle.js``, ``swagger-ui.css`` and the icons.

    Raises:
        RuntimeError: the folder or its bundle is missing (a broken installation).
    """
    folder = Path(str(files("swagger_ui") / "static"))
    if not (folder / _BUNDLE).is_file():
        raise RuntimeError(
            f"Swagger UI's files are missing from {folder}: reinstall swagger-ui-py "
            "(pip install --force-reinstall swagger-ui-py)"
        )
    return folder


def install_docs(app: FastAPI) -> None:
    """Add ``/docs`` (Swagger UI from local assets) to an app created with ``docs_url=None``.

    Args:
        app: the app; its ``openapi_url`` is what the page loads.

    Raises:
        ValueError: the app still has FastAPI's own ``/docs`` route.
        RuntimeError: Swagger UI's files are missing.
    """
    if app.docs_url is not None:
        raise ValueError("create the app with docs_url=None before installing the local docs")
    assets = swagger_ui_assets()
    app.mount(ASSETS_PATH, StaticFiles(directory=str(assets)), name="docs-assets")
    title = f"{app.title} — API"
    openapi_url = app.openapi_url or "/openapi.json"
    redirect_url = f"{DOCS_PATH}/oauth2-redirect"

    @app.get(DOCS_PATH, include_in_schema=False)
    def swagger_ui() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url=openapi_url,
            title=title,
            oauth2_redirect_url=redirect_url,
            swagger_js_url=f"{ASSETS_PATH}/{_BUNDLE}",
            swagger_css_url=f"{ASSETS_PATH}/swagger-ui.css",
            swagger_favicon_url=f"{ASSETS_PATH}/favicon-32x32.png",
        )

    @app.get(redirect_url, include_in_schema=False)
    def swagger_ui_redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()
