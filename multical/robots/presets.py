"""Robot presets. Each is the flange model of its datasheet in this project's MDH convention."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from multical.robots.model import Robot

# Staubli TX90, Table 2 of the paper (digest): theta_deg, d_mm, a_mm, alpha_deg, beta_deg.
_TX90_ROWS_DEG = [
    (0.0, 150.0, 50.0, 90.0, 0.0),
    (90.0, -50.0, 425.0, 0.0, 0.0),
    (90.0, 0.0, 0.0, 90.0, 0.0),
    (0.0, 425.0, 0.0, -90.0, 0.0),
    (0.0, 0.0, 0.0, 90.0, 0.0),
    (0.0, 100.0, 0.0, 0.0, 0.0),
]
# Joint ranges of the TX90 datasheet (deg), in the MDH joint coordinate q of the table above.
_TX90_LIMITS_DEG = [
    (-180.0, 180.0),
    (-130.0, 147.5),
    (-145.0, 145.0),
    (-270.0, 270.0),
    (-115.0, 140.0),
    (-270.0, 270.0),
]


def staubli_tx90() -> Robot:
    """Staubli TX90 (repeatability 0.03 mm), flange model: link 6 has d = 100 mm, a = 0."""
    rows = np.array(_TX90_ROWS_DEG)
    mdh = np.column_stack(
        [
            np.deg2rad(rows[:, 0]),
            rows[:, 1],
            rows[:, 2],
            np.deg2rad(rows[:, 3]),
            np.deg2rad(rows[:, 4]),
        ]
    )
    return Robot("staubli_tx90", mdh, np.deg2rad(np.array(_TX90_LIMITS_DEG)), (425.0, 425.0))


PRESETS: dict[str, Callable[[], Robot]] = {"staubli_tx90": staubli_tx90}


def preset(model: str) -> Robot:
    """The preset robot called ``model``; raises KeyError naming the known presets."""
    try:
        return PRESETS[model]()
    except KeyError:
        raise KeyError(
            f"unknown robot model {model!r}; known presets: {', '.join(sorted(PRESETS))}"
        ) from None
