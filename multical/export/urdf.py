"""URDF of an MDH table: one revolute joint per MDH row, beta included, exact kinematics.

Link i of the Hayati table is ``T_{i-1,i} = Rz(theta_i + q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)
Ry(beta_i)``. Since ``Rz(theta + q) = Rz(theta) Rz(q)``, the chain is
``Rz(q_1) [Rz(theta_1)^-1 ...]``; written for URDF (a joint = a fixed origin, then a turn
about its axis):

    joint i origin = C_{i-1} Rz(theta_i),  axis z,  C_i = Tz(d_i) Tx(a_i) Rx(alpha_i) Ry(beta_i)

with ``C_0 = I``; the link frames ``link_i`` of the URDF are then the frames ``i - 1`` turned
by ``theta_i + q_i`` (the MDH frame i is ``link_i`` times ``C_i``). Fixed joints add the
flange (frame N of the flange table) and the ``tcp`` (the ball centre, frame N of the TCP
table, with the flange's axes). URDF lengths are metres: mm / 1000, written with 17
significant digits so the file reproduces the model to round-off. The URDF joint value is
the MDH joint coordinate ``q`` (the theta offsets are in the origins), so the limits are the
robot's ``joint_limits_rad`` unchanged.
"""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
from numpy.typing import NDArray

from multical.kinematics.mdh import ALPHA, BETA, THETA, A, D
from multical.kinematics.transforms import inv_T, make_T, rot_x, rot_y, rot_z

Array = NDArray[np.float64]


def link_constant(row: Array) -> Array:
    """(4, 4) ``Tz(d) Tx(a) Rx(alpha) Ry(beta)`` of one MDH row (theta_rad, d_mm, a_mm,
    alpha_rad, beta_rad), mm."""
    T_z = make_T(np.eye(3), [0.0, 0.0, row[D]])
    T_x = make_T(np.eye(3), [row[A], 0.0, 0.0])
    return (
        T_z @ T_x @ make_T(rot_x(row[ALPHA]), np.zeros(3)) @ make_T(rot_y(row[BETA]), np.zeros(3))
    )


def rpy_from_R(R: Array) -> Array:
    """URDF roll, pitch, yaw (rad) of a rotation: ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

    Yaw first, then roll and pitch from ``Rz(-yaw) R = Ry(pitch) Rx(roll)``, whose second row is
    ``(0, cos roll, -sin roll)`` whatever the pitch: the rotation is rebuilt to round-off also
    near gimbal lock, where roll and yaw taken each from two entries of size cos(pitch) lose
    eps / cos(pitch) (1.5e-6 rad at cos(pitch) ~ 1e-10: a generated URDF chain's round trip).
    """
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    c, s = np.cos(yaw), np.sin(yaw)
    row0, row1 = c * R[0] + s * R[1], c * R[1] - s * R[0]  # rows 0 and 1 of Rz(-yaw) R
    roll = float(np.arctan2(-row1[2], row1[1]))
    pitch = float(np.arctan2(-R[2, 0], row0[0]))
    return np.array([roll, pitch, yaw])


def _fmt(v: float) -> str:
    return repr(float(v))


def _origin(T_mm: Array) -> str:
    xyz = " ".join(_fmt(v / 1000.0) for v in T_mm[:3, 3])
    rpy = " ".join(_fmt(v) for v in rpy_from_R(T_mm[:3, :3]))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def urdf_string(
    flange_mdh: Array,
    tcp_mdh: Array | None = None,
    joint_limits_rad: Array | None = None,
    name: str = "robot",
    effort_Nm: float = 1000.0,
    velocity_rad_s: float | Array = 10.0,
    T_base_frame0: Array | None = None,
    T_frameN_flange: Array | None = None,
) -> str:
    """URDF text of a serial robot.

    flange_mdh : (N, 5) flange table (theta_rad, d_mm, a_mm, alpha_rad, beta_rad);
    tcp_mdh : (N, 5) TCP table (the rod folded into the last row), adds the fixed link
        ``tcp``; joint_limits_rad : (N, 2) in the MDH joint coordinate q (default +-2 pi).
    velocity_rad_s : one speed or (N,) joint speeds, rad/s; T_base_frame0, T_frameN_flange :
        the robot's fixed base and flange frames (``Robot``), mm, None for the identity: the
        first joint's origin starts at ``T_base_frame0``, ``flange`` is frame N times
        ``T_frameN_flange`` (the ``tcp`` stays on frame N, where the rod is described).
    Links: ``base_link``, ``link_1`` ... ``link_N``, ``flange``, ``tcp``; joints ``joint_1``...
    """
    m = np.asarray(flange_mdh, dtype=float)
    if m.ndim != 2 or m.shape[1] != 5:
        raise ValueError(f"flange_mdh has shape {m.shape}; expected (N, 5)")
    N = m.shape[0]
    lim = (
        np.tile([-2 * np.pi, 2 * np.pi], (N, 1))
        if joint_limits_rad is None
        else np.asarray(joint_limits_rad, dtype=float)
    )
    if lim.shape != (N, 2):
        raise ValueError(f"joint_limits_rad has shape {lim.shape}; expected ({N}, 2), rad")
    out = ['<?xml version="1.0"?>', f"<robot name={quoteattr(name)}>", '  <link name="base_link"/>']
    C_prev = np.eye(4) if T_base_frame0 is None else np.asarray(T_base_frame0, dtype=float)
    speeds = np.broadcast_to(np.asarray(velocity_rad_s, dtype=float), (N,))
    parent = "base_link"
    for i in range(N):
        origin = C_prev @ make_T(rot_z(m[i, THETA]), np.zeros(3))
        child = f"link_{i + 1}"
        out += [
            f'  <link name="{child}"/>',
            f'  <joint name="joint_{i + 1}" type="revolute">',
            f'    <parent link="{parent}"/>',
            f'    <child link="{child}"/>',
            f"    {_origin(origin)}",
            '    <axis xyz="0 0 1"/>',
            f'    <limit lower="{_fmt(lim[i, 0])}" upper="{_fmt(lim[i, 1])}" '
            f'effort="{_fmt(effort_Nm)}" velocity="{_fmt(speeds[i])}"/>',
            "  </joint>",
        ]
        C_prev = link_constant(m[i])
        parent = child
    T_tool = np.eye(4) if T_frameN_flange is None else np.asarray(T_frameN_flange, dtype=float)
    out += _fixed("flange", parent, C_prev @ T_tool)
    if tcp_mdh is not None:
        t = np.asarray(tcp_mdh, dtype=float)
        if t.shape != m.shape:
            raise ValueError(f"tcp_mdh has shape {t.shape}; expected {m.shape} like flange_mdh")
        # Only the last row differs (the rod fold): tcp in the flange frame.
        out += _fixed("tcp", "flange", inv_T(C_prev @ T_tool) @ link_constant(t[-1]))
    out.append("</robot>")
    return "\n".join(out) + "\n"


def _fixed(name: str, parent: str, T_parent_child_mm: Array) -> list[str]:
    return [
        f'  <link name="{name}"/>',
        f'  <joint name="{name}_joint" type="fixed">',
        f'    <parent link="{parent}"/>',
        f'    <child link="{name}"/>',
        f"    {_origin(T_parent_child_mm)}",
        "  </joint>",
    ]


def write_urdf(path: str | Path, text: str) -> None:
    Path(path).write_text(text)
