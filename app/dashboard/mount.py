"""Mount the pages (and the viser client page) on the app, and serve the static assets.

A Mount is used rather than ``include_router`` so the pages are not API routes (they answer
with HTML and redirects, stay out of the OpenAPI, and the API's route audit in
tests/app/test_authorization.py covers only the API). The mount is at the root but matches a
request only when one of its own routes does, so it never shadows routes added after it.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, FastAPI
from fastapi.staticfiles import StaticFiles
from starlette.routing import Match, Mount

from app.dashboard.admin import router as admin_router
from app.dashboard.audit import router as audit_router
from app.dashboard.exports import router as exports_router
from app.dashboard.live import router as live_router
from app.dashboard.mount_paths import STATIC_DIR
from app.dashboard.pages import router as pages_router
from app.viewer.endpoints import page_router as viewer_page_router


class PageMount(Mount):
    def matches(self, scope: Any) -> tuple[Match, Any]:
        if scope["type"] != "http":
            return Match.NONE, {}
        if any(route.matches(scope)[0] is not Match.NONE for route in self.routes):
            return super().matches(scope)
        return Match.NONE, {}


def install(app: FastAPI) -> None:
    pages = APIRouter()
    for router in (pages_router, live_router, exports_router, admin_router, audit_router):
        pages.include_router(router)
    pages.include_router(viewer_page_router)
    app.router.routes.append(PageMount("", app=pages))
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
