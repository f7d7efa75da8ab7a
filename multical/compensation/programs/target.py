"""One target of a controller program, as a parser hands it to the compensation: a Cartesian
pose (:class:`PoseTarget`) or a joint position (:class:`JointTarget`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from multical.compensation.programs.text import Atom, format_like

Array = NDArray[np.float64]

Render = Callable[[Array, Array, NDArray[np.int64]], list[tuple[Atom, str]]]
"""(corrected T_frame_tool (4, 4) mm, joints q_rad (6,), branch flags (3,)) -> the atoms to
replace and their new text."""

Score = Callable[[Array, NDArray[np.int64]], Array]
"""(candidate joints (m, 6) rad, their flags (m, 3)) -> (m,) mismatch with the program's
configuration data (0: the program's own branch and turn)."""


@dataclass(frozen=True)
class PoseTarget:
    """name : the program's name for it (or ``MoveL@12`` for an inline one); offset : where
    it starts in the text; T_frame_tool (4, 4) mm : the target, the tool frame in the program
    frame; T_base_frame (4, 4) mm : the program frame (work object, BASE) in the robot base;
    T_flange_tool (4, 4) mm : the tool the target is for; score : None without configuration
    data (the branch nearest the previous target's is taken); previous_q_rad (6,) : the joints
    of a joint move just before it in the program, which the nearest branch is measured from
    (None: from the previous target)."""

    name: str
    offset: int
    T_frame_tool: Array
    T_base_frame: Array
    T_flange_tool: Array
    render: Render
    score: Score | None
    previous_q_rad: Array | None = None


@dataclass(frozen=True)
class JointTarget:
    """A joint position of a program (RAPID jointtarget, KRL E6AXIS / AXIS, URScript joint
    list), read as the controller's joints: the model's joint coordinate q with its zeros and
    signs. name : the program's name for it (or ``MoveAbsJ@12``); offset : where it starts in
    the text; atoms : the six joint values as written; unit : the file's, ``deg`` or ``rad``;
    T_flange_tool (4, 4) mm : the tool in force for it (the flange where the program names
    none held by the robot): where its point is checked."""

    name: str
    offset: int
    atoms: list[Atom]
    unit: Literal["deg", "rad"]
    T_flange_tool: Array

    def q_rad(self) -> Array:
        """(6,) the joints as written, rad."""
        q = np.array([float(a.text) for a in self.atoms])
        return np.deg2rad(q) if self.unit == "deg" else q

    def render(self, q_rad: Array) -> list[tuple[Atom, str]]:
        """The atoms and their new text for joints q_rad (6,), in the file's unit and style."""
        if self.unit == "deg":
            values, unit = np.rad2deg(q_rad), "deg"
        else:
            values, unit = np.asarray(q_rad), "joint_rad"
        return [
            (a, format_like(float(v), a, unit)) for a, v in zip(self.atoms, values, strict=True)
        ]
