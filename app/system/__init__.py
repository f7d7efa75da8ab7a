"""Health, metrics and the audit log."""
