"""``multical gateway plc-test`` against the PLC simulator (a real asyncua server): our PLC
program passes every clause; a program breaking one rule of the contract on purpose fails
that clause, and only it, with the fix."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from multical.cell import CellConfig
from multical.cli.main import main
from multical.gateway.config import PlcConfig, Timing
from multical.gateway.conformance import Conformance, Report, plc_test
from multical.gateway.nodes import NodeMap
from multical.gateway.plc import PlcLink
from multical.gateway.simulator import PlcSimulator, SimulatorConfig, SimulatorThread
from tests.support.aio import run_async
from tests.support.liveserver import free_port

PASSWORD = "plc-password-0123"
JOINTS_DEG = [0.0, 10.0, 90.0, 0.0, 45.0, 0.0]


# always producing unless stopped; a move takes 0.5 s wall: a withdrawal lands mid-move
def _cell() -> CellConfig:
    return CellConfig(seed=3, production_s=1e9, intermission_s=1.0, time_scale=2.0, target_s=1.0)


def _simulator(folder: Path, broken: frozenset[str] = frozenset()) -> SimulatorThread:
    sim = PlcSimulator(
        _cell(),
        SimulatorConfig(
            endpoint=f"opc.tcp://127.0.0.1:{free_port()}",
            cert_dir=folder,
            users={"multical": PASSWORD},
            allow_none=True,
            scan_wall_s=0.01,
            scan_jitter=0.5,
            broken=broken,
            auto_mount=True,  # a sensor sees the device once it is asked for
        ),
    )
    thread = SimulatorThread(sim)
    thread.start()
    return thread


def _run(endpoint: str) -> Report:
    config = PlcConfig(endpoint, "None", user="multical", password=PASSWORD)
    timing = Timing(reconnect_s=0.2, publish_ms=10.0, move_timeout_s=20.0, handshake_timeout_s=3.0)
    # the simulated robot leaves production in the scan after JobActive or StopFlag (a
    # reaction like a take-up: as long as handshake_timeout_s); a program that ignores
    # them is timed out after that, not after move_timeout_s once per clause
    link = PlcLink(config, NodeMap(), timing)
    # on a thread of its own: a browser test of the same worker may hold this thread's loop
    return run_async(plc_test(link, JOINTS_DEG, leave_production_s=timing.handshake_timeout_s))


def test_the_robot_may_take_move_timeout_s_to_leave_production_by_default() -> None:
    link = PlcLink(PlcConfig("opc.tcp://127.0.0.1:9", "None"), NodeMap(), Timing(move_timeout_s=42))
    assert Conformance(link, JOINTS_DEG).leave_production_s == 42
    assert Conformance(link, JOINTS_DEG, leave_production_s=3).leave_production_s == 3


@pytest.mark.parametrize(
    ("broken", "clause"),
    [
        ("v1", "not while producing"),
        ("no_withdrawal_ack", "withdrawal acknowledged"),
        ("echo_at_latch", "echo of the request taken up"),
        ("keeps_in_position", "done"),
        ("ignores_stop_flag", "stop flag"),
        ("ignores_job_active", "job active"),
        ("accepts_while_producing", "not while producing"),
        ("mounts_unasked", "mount"),
    ],
)
def test_a_program_breaking_one_rule_fails_that_clause(
    tmp_path: Path, broken: str, clause: str
) -> None:
    thread = _simulator(tmp_path, frozenset({broken}))
    try:
        report = _run(thread.simulator.config.endpoint)
    finally:
        thread.close()
    failed = [c for c in report.clauses if not c.ok]
    assert failed and failed[0].name == clause, report.lines(3.0)
    if broken != "v1":  # the old program has no sequence at all: everything after fails too
        assert [c.name for c in failed] == [clause], report.lines(3.0)
    assert not report.ok and failed[0].fix and failed[0].seen
    if broken == "ignores_job_active":  # no intermission: waited out once, then not tried
        skipped = [c.skipped for c in report.clauses if c.skipped]
        assert skipped[0].startswith("Robot.State stayed 'producing'"), report.lines(3.0)
        assert len(skipped) > 1, report.lines(3.0)
        assert all(s == f"not tried: {skipped[0]}" for s in skipped[1:]), report.lines(3.0)


def test_our_simulator_passes_every_clause_through_the_command(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    thread = _simulator(tmp_path / "plc")
    config = tmp_path / "cell.toml"
    config.write_text(
        "\n".join(
            [
                "[service]",
                'url = "http://127.0.0.1:9"',
                'token_env = "MULTICAL_GATEWAY_TOKEN"',
                "[plc]",
                f'endpoint = "{thread.simulator.config.endpoint}"',
                'security = "None"',
                'user = "multical"',
                'password_env = "MULTICAL_OPCUA_PASSWORD"',
                "[timing]",
                "reconnect_s = 0.2",
                "publish_ms = 10",
                "move_timeout_s = 20",
                "handshake_timeout_s = 3",
            ]
        )
        + "\n"
    )
    monkeypatch.setenv("MULTICAL_GATEWAY_TOKEN", "mcg_unused")
    monkeypatch.setenv("MULTICAL_OPCUA_PASSWORD", PASSWORD)
    try:
        # on a thread of its own, as in a process of its own: a browser test of the same
        # worker may hold this thread's event loop
        with ThreadPoolExecutor(1) as pool:
            code = pool.submit(main, ["gateway", "plc-test", "--config", str(config)]).result()
    finally:
        thread.close()
    out = capsys.readouterr().out
    assert code == 0, out
    assert "FAIL" not in out and "SKIP" not in out
    assert "PASS: 10 of 10 clauses" in out
    assert "PASS  mount:" in out and "PASS  not while producing:" in out
    assert "PASS  withdrawal acknowledged:" in out and "scan margin: requests taken up" in out
