"""The OPC UA tests reuse tests/app's live-server helpers (a real ``multical serve``)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "app"))
