"""Generated URDF documents for the import's caps (tests/robots) and the upload route's
ordering test (tests/app): a bare serial chain, as short per joint as a URDF gets."""

from __future__ import annotations

import itertools

# a 19,586-joint chain: parsed in full, it held SQLite's write lock for seconds
HUGE_N_JOINTS = 19_586


def chain(n_joints: int = HUGE_N_JOINTS, kind: str = "revolute", tail: str = "</robot>") -> str:
    """``n_joints`` joints of type ``kind`` in a chain (links named in hex, each followed by
    the joint to it); ``tail`` ends the document (give another to break its end)."""
    names = [f"{i:x}" for i in range(n_joints + 1)]
    parts = ['<robot name="chain"><link name="0"/>']
    for parent, child in itertools.pairwise(names):
        parts.append(
            f'<link name="{child}"/><joint name="{child}" type="{kind}">'
            f'<parent link="{parent}"/><child link="{child}"/></joint>'
        )
    return "".join(parts) + tail
