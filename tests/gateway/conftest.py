"""The live service the PLC tests run the bridge against, and the rigs they start.

``admin_service``: ``multical serve`` (SQLite) in the module's own folder, with an admin's
bearer client (``op``); ``rigs``: the PLC simulators and bridges a test starts, closed after
it."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from tests.support.databases import new_database
from tests.support.liveserver import multical
from tests.support.opcua import PatientServer, Rig


@pytest.fixture(scope="module")
def admin_service(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[dict[str, Any]]:
    folder = tmp_path_factory.mktemp(request.module.__name__.rsplit(".", 1)[-1])
    server = PatientServer(new_database("sqlite", folder), folder)
    try:
        env = server.env
        multical(env, "admin", "create-user", "boss", "--role", "admin", "--password-stdin",
                 stdin="correct horse battery\n")  # fmt: skip
        admin = multical(env, "admin", "create-token", "--user", "boss")
        with httpx.Client(
            base_url=server.url, headers={"Authorization": f"Bearer {admin}"}, timeout=120
        ) as op:
            yield {"server": server, "op": op}
    finally:
        server.stop()


@pytest.fixture
def rigs() -> Iterator[list[Rig]]:
    made: list[Rig] = []
    yield made
    for r in made:
        r.close()
