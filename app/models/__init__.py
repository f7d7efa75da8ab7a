"""All tables (imported here so ``Base.metadata`` is complete for Alembic)."""

from app.models.auth import ROLES, ApiToken, GatewayToken, User, UserSession
from app.models.base import Base, utcnow
from app.models.jobs import IngestBatch, Job, JobTarget
from app.models.measurement import SESSION_KINDS, MeasurementSession, Reading
from app.models.monitoring import Alarm, AuditEntry, Schedule
from app.models.robots import Cell, Fixture, ParameterVersion, Robot, Rod

__all__ = [
    "ROLES",
    "SESSION_KINDS",
    "Alarm",
    "ApiToken",
    "AuditEntry",
    "Base",
    "Cell",
    "Fixture",
    "GatewayToken",
    "IngestBatch",
    "Job",
    "JobTarget",
    "MeasurementSession",
    "ParameterVersion",
    "Reading",
    "Robot",
    "Rod",
    "Schedule",
    "User",
    "UserSession",
    "utcnow",
]
