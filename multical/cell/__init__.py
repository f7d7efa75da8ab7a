"""A virtual robot cell that speaks the gateway contract (docs/gateway.md).

The reference gateway client integrators copy (:mod:`multical.cell.client`,
:mod:`multical.cell.journal`), backed by the simulator (:mod:`multical.cell.physics`) in a
production / intermission loop (:mod:`multical.cell.virtual`); ``multical cell`` runs it.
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
from multical.cell.journal import BatchJournal, BatchRecord
from multical.cell.physics import Accuracy, CellPhysics, Measured, drift_rates_per_s
from multical.cell.virtual import (
    FIXTURE_W_MM,
    CellConfig,
    CellCounters,
    CycleReport,
    JobReport,
    TruthAt,
    VirtualCell,
)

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
    "JobReport",
    "Measured",
    "RetryPolicy",
    "TruthAt",
    "VirtualCell",
    "batch_key",
    "drift_rates_per_s",
]
