"""Errors of the command line itself (kept import-free: ``multical --help`` loads this)."""


class UsageError(Exception):
    """A user error found by the CLI itself."""
