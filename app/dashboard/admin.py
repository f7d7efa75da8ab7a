"""Admin pages for the plant's equipment: cells, robots, rods and fixtures."""

from __future__ import annotations

from fastapi import APIRouter

router = APIRouter()
