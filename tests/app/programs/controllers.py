"""Calibrations for the controller-program tests through the service: noise-free calibrations
of virtual robots with geometric errors (no compliance, no sag), as tests/compensation does,
with the error draw's seed chosen: two seeds are two versions with different tables."""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi.testclient import TestClient

import multical
from multical.cli.plan import default_fixture
from multical.robots.presets import preset
from multical.simulate.session import SimulationNoise, paper_virtual_robot, simulate_session
from tests.compensation import programs_support as ps
from tests.support.api import ok
from tests.support.world import World

PROGRAMS = {"rapid": ps.rapid_program, "krl": ps.krl_program, "urscript": ps.ur_program}
"""Per format the test program (from the calibration's nominal model) and its target lines."""
MODELS = {"rapid": "abb_irb2600", "krl": "kuka_kr16", "urscript": "ur5e"}
FILE_NAMES = {"rapid": "Seam.mod", "krl": "SEAM_K16.dat", "urscript": "seam_program.script"}


def calibrated(model: str, seed: int) -> dict[str, Any]:
    """A multical.result/1 of the preset ``model`` with the errors drawn from ``seed``."""
    robot = preset(model)
    vr = paper_virtual_robot(np.random.default_rng(seed), robot, compliance=False, rod_sag=False)
    session, _ = simulate_session(
        virtual=vr,
        T_base_W=default_fixture(robot),
        per_position=8,
        seed=4,
        noise=SimulationNoise(0.0),
    )
    return multical.calibrate(session).to_dict()


def program(fmt: str, result: dict[str, Any]) -> tuple[str, set[int]]:
    """The test program of ``fmt`` for that calibration's nominal model, and its target lines
    (1-based)."""
    return PROGRAMS[fmt](multical.load_result(result))


def changed_lines(a: str, b: str) -> set[int]:
    """The 1-based lines where ``a`` and ``b`` differ (their line endings included)."""
    la, lb = a.splitlines(keepends=True), b.splitlines(keepends=True)
    assert len(la) == len(lb), "a line was added or removed"
    return {i for i, (x, y) in enumerate(zip(la, lb, strict=True), start=1) if x != y}


def activate_version(client: TestClient, world: World, result: dict[str, Any]) -> int:
    """``result`` posted as a parameter version of robot A and activated; its id."""
    op = world.auth("operator")
    url = f"/api/v1/robots/{world.robots['A'].id}/parameter-versions"
    v = ok(client.post(url, json={"result": result}, headers=op))
    ok(client.post(f"/api/v1/parameter-versions/{v['id']}/activate", headers=op))
    return int(v["id"])


def upload_text(client: TestClient, world: World, text: str, query: str) -> Any:
    """``text`` uploaded as a program of robot A (``text/plain``, the query as given)."""
    return client.post(
        f"/api/v1/robots/{world.robots['A'].id}/programs?{query}",
        content=text.encode("utf-8"),
        headers=world.auth("operator") | {"Content-Type": "text/plain"},
    )
