"""`/redoc` served entirely from this origin.

fastapi-offline ships the Swagger UI and ReDoc assets, so `/docs` needs no CDN. ReDoc's
bundle still hard-codes one image, the Redocly logo on `cdn.redoc.ly`; on a network without
internet that is a failed request on every page view, and on one with internet a request to a
third party. The bundle is served here with that URL swapped for an inline blank image.
"""

from __future__ import annotations

import functools
from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.openapi.docs import get_redoc_html
from fastapi.responses import HTMLResponse, Response

router = APIRouter(include_in_schema=False)

LOGO = "https://cdn.redoc.ly/redoc/logo-mini.svg"
BLANK = "data:image/svg+xml,%3Csvg%20xmlns=%27http://www.w3.org/2000/svg%27/%3E"
JS_PATH = "/docs-assets/redoc.standalone.js"


@functools.cache
def _bundle() -> bytes:
    import fastapi_offline

    js = Path(fastapi_offline.__file__).parent / "static" / "redoc.standalone.js"
    return js.read_text(encoding="utf-8").replace(LOGO, BLANK).encode("utf-8")


@router.get(JS_PATH)
def redoc_js() -> Response:
    return Response(
        _bundle(),
        media_type="text/javascript",
        headers={"Cache-Control": "public, max-age=86400"},
    )


@router.get("/redoc")
def redoc(request: Request) -> HTMLResponse:
    root = request.scope.get("root_path", "")
    return get_redoc_html(
        openapi_url=f"{root}/openapi.json",
        title="Winnow - ReDoc",
        redoc_js_url=f"{root}{JS_PATH}",
        redoc_favicon_url=f"{root}/static-offline-docs/favicon.png",
        with_google_fonts=False,
    )
