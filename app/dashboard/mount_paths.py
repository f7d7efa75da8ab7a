"""Where the dashboard's files are (one place for the mount and the routes that serve them)."""

from pathlib import Path

STATIC_DIR = Path(__file__).parent / "static"
