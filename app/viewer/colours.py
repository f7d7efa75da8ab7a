"""One colour scale, in mm, for every error the 3D view draws: the model error map over the
work volume and the measured error points (a check's drift per target, a validation's errors
after calibration), so the same colour means the same number of millimetres everywhere. It
runs from 0 to a round value at or above the largest error shown and the robot's alarm level
(viridis' stops: dark violet at 0, through blue and green, to yellow at the top); the legend
marks the robot's warning and alarm levels on it."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

# viridis at 0, 1/4, 1/2, 3/4 and 1 (matplotlib's table), linearly interpolated
STOPS = np.array(
    [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=float
)

# The session's point clouds (its TCPs: measured, nominal, calibrated) in colours that no
# value of the error scale has, so that a session's point is never read as a number of
# millimetres: viridis runs through the hues from 54 degrees (its yellow) over green and
# blue to 288 (its violet); these are a grey and the magenta family (hue 320), which it
# never reaches, told apart by lightness and by their markers' shapes (draw.clouds).
SESSION_MEASURED = (215, 40, 160)  # magenta
SESSION_NOMINAL = (150, 150, 150)  # grey
SESSION_CALIBRATED = (240, 120, 200)  # pink
# A compensated program's targets: the nominal point brown (hue 25, darker than the robot's
# orange links), an unreachable target red (hue 0): viridis reaches neither; the compensated
# point and the correction are on the scale.
PROGRAM_NOMINAL = (150, 75, 20)  # brown
PROGRAM_UNREACHABLE = (225, 30, 30)  # red


def hex_rgb(rgb: tuple[int, int, int]) -> str:
    return "#{:02x}{:02x}{:02x}".format(*rgb)


def nice_ticks(hi: float, n: int = 5) -> list[float]:
    """0 and round steps (1, 2, 2.5, 5 x 10^k) up to at least ``hi``, about ``n`` of them."""
    raw = max(hi, 1e-6) / (n - 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw - 1e-12)
    count = math.ceil(hi / step - 1e-9)
    return [round(k * step, 9) for k in range(max(count, 1) + 1)]


@dataclass(frozen=True)
class ColourScale:
    """max_mm : the value drawn at the top (yellow); ticks_mm : the legend's labelled values;
    warning_mm, alarm_mm : the robot's levels, marked on the legend."""

    max_mm: float
    ticks_mm: tuple[float, ...]
    warning_mm: float
    alarm_mm: float

    @classmethod
    def covering(cls, values_mm: list[float], warning_mm: float, alarm_mm: float) -> ColourScale:
        ticks = nice_ticks(max([*values_mm, alarm_mm, 1e-3]))
        return cls(float(ticks[-1]), tuple(ticks), warning_mm, alarm_mm)

    def colours(self, error_mm: NDArray[np.float64]) -> NDArray[np.uint8]:
        """(m, 3) RGB of errors (m,) in mm."""
        t = np.clip(np.asarray(error_mm, dtype=float) / self.max_mm, 0.0, 1.0)
        x = t * (len(STOPS) - 1)
        i = np.minimum(x.astype(int), len(STOPS) - 2)
        f = (x - i)[:, None]
        rgb = STOPS[i] * (1 - f) + STOPS[i + 1] * f
        return np.asarray(np.rint(rgb), dtype=np.uint8).reshape(-1, 3)

    def hex(self, value_mm: float) -> str:
        r, g, b = (int(c) for c in self.colours(np.array([value_mm]))[0])
        return f"#{r:02x}{g:02x}{b:02x}"
