"""All tables (imported here so ``Base.metadata`` is complete for Alembic)."""

from app.models.auth import ROLES, TOKEN_SCOPES, ApiToken, GatewayToken, User, UserSession
from app.models.base import Base, utcnow
from app.models.jobs import IngestBatch, Job, JobTarget, Recalibration
from app.models.measurement import SESSION_KINDS, MeasurementSession, Reading
from app.models.monitoring import (
    Alarm,
    AlarmComment,
    AuditEntry,
    CheckResult,
    CheckSet,
    MonitorState,
    Notification,
    Schedule,
)
from app.models.programs import PROGRAM_KINDS, CompensatedProgram
from app.models.robots import (
    Cell,
    Fixture,
    ParameterVersion,
    RecordedVerdict,
    Robot,
    RobotModel,
    Rod,
)

__all__ = [
    "PROGRAM_KINDS",
    "ROLES",
    "SESSION_KINDS",
    "TOKEN_SCOPES",
    "Alarm",
    "AlarmComment",
    "ApiToken",
    "AuditEntry",
    "Base",
    "Cell",
    "CheckResult",
    "CheckSet",
    "CompensatedProgram",
    "Fixture",
    "GatewayToken",
    "IngestBatch",
    "Job",
    "JobTarget",
    "MeasurementSession",
    "MonitorState",
    "Notification",
    "ParameterVersion",
    "Reading",
    "Recalibration",
    "RecordedVerdict",
    "Robot",
    "RobotModel",
    "Rod",
    "Schedule",
    "User",
    "UserSession",
    "utcnow",
]
