"""The curator web UI at `/ui`: static files shipped in the package, no build step, no CDN.

The page itself holds no data; every figure it shows comes from the API with the key the user
enters, so the UI can do exactly what that key's role can do and nothing more. Assets are served
from a fixed table built from the package directory: a request's path is looked up, never joined
onto a filesystem path.
"""

from __future__ import annotations

import functools
from importlib import resources

from fastapi import APIRouter
from fastapi.responses import RedirectResponse, Response

from service.errors import NotFound

router = APIRouter(include_in_schema=False)

_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".svg": "image/svg+xml",
}
# The page talks only to this origin, runs only its own scripts, and may not be framed.
_CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data: blob:; connect-src 'self'; frame-ancestors 'none'; base-uri 'none'"
)
_HEADERS = {
    "Content-Security-Policy": _CSP,
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}


@functools.cache
def _assets() -> dict[str, tuple[bytes, str]]:
    root = resources.files("service.ui") / "static"
    out: dict[str, tuple[bytes, str]] = {}
    for sub in ("", "vendor/"):
        folder = root / sub if sub else root
        for entry in folder.iterdir():
            suffix = "." + entry.name.rsplit(".", 1)[-1]
            if entry.is_file() and suffix in _TYPES:
                out[sub + entry.name] = (entry.read_bytes(), _TYPES[suffix])
    return out


def _send(name: str) -> Response:
    asset = _assets().get(name)
    if asset is None:
        raise NotFound(f"no UI asset {name!r}")
    body, media_type = asset
    headers = {**_HEADERS, "Cache-Control": "no-cache"}
    return Response(body, media_type=media_type, headers=headers)


@router.get("/")
def root() -> RedirectResponse:
    return RedirectResponse("/ui/", status_code=307)


@router.get("/ui")
def ui_redirect() -> RedirectResponse:
    return RedirectResponse("/ui/", status_code=307)


@router.get("/ui/")
def index() -> Response:
    return _send("index.html")


@router.get("/ui/{name:path}")
def asset(name: str) -> Response:
    return _send(name)
