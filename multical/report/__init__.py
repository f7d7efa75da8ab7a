"""The accuracy report: one self-contained HTML page of a calibration (docs/models.md)."""

from multical.report.html import accuracy_report, write_report

__all__ = ["accuracy_report", "write_report"]
