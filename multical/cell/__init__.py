"""A virtual robot cell that speaks the gateway contract (docs/gateway.md).

The reference gateway client integrators copy (:mod:`multical.cell.client`,
:mod:`multical.cell.journal`, one job's run in :mod:`multical.cell.jobs`), backed by the
simulator (:mod:`multical.cell.config`, :mod:`multical.cell.physics`,
:mod:`multical.cell.truth`) in a production / intermission loop (:mod:`multical.cell.virtual`);
``multical cell`` runs it. The OPC UA bridge (:mod:`multical.gateway`) reuses the client,
journal and job runner.
Standard library and numpy only: it never imports the service.
"""

from multical.cell.client import (
    ClientStats,
    GatewayClient,
    GatewayError,
    GatewayUnavailable,
    RetryPolicy,
    batch_key,
)
from multical.cell.config import FIXTURE_W_MM, CellConfig, physics_of
from multical.cell.jobs import CellCounters, Instrument, JobReport, JobRunner, Reading, TargetFailed
from multical.cell.journal import BatchJournal, BatchRecord
from multical.cell.physics import Accuracy, CellPhysics, Measured, drift_rates_per_s
from multical.cell.truth import SimulatedCell, TruthAt
from multical.cell.virtual import CycleReport, VirtualCell

__all__ = [
    "FIXTURE_W_MM",
    "Accuracy",
    "BatchJournal",
    "BatchRecord",
    "CellConfig",
    "CellCounters",
    "CellPhysics",
    "ClientStats",
    "CycleReport",
    "GatewayClient",
    "GatewayError",
    "GatewayUnavailable",
    "Instrument",
    "JobReport",
    "JobRunner",
    "Measured",
    "Reading",
    "RetryPolicy",
    "SimulatedCell",
    "TargetFailed",
    "TruthAt",
    "VirtualCell",
    "batch_key",
    "drift_rates_per_s",
    "physics_of",
]
