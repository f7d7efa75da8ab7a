"""A bare FastAPI app, bench/gateway.py's reference: one route that does nothing (204 to any
GET or POST), served by the same uvicorn as ``multical serve``."""

from __future__ import annotations

from fastapi import FastAPI, Response

app = FastAPI()


@app.api_route("/{path:path}", methods=["GET", "POST"])
async def nothing() -> Response:
    return Response(status_code=204)
