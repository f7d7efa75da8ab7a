"""Static and sampled dynamic collision checks with capsules, boxes and the table plane.

The moving bodies are capsules (a segment and a radius) built from the kinematic chain of the
TCP model: the upper arm (from the shoulder offset point to the elbow), the forearm (elbow to
wrist centre), the wrist (wrist centre to flange) and the two rod segments (flange to bend,
bend to just short of the ball). The obstacles, for the device at mounting position j:

- the **fixture**: an axis-aligned box in W (default: the paper's 500 x 300 x 151 mm fixture,
  its top plate ``DEVICE_HEIGHT_MM`` below the datum points);
- the **device** at mounting j: a block in the closed octant behind the ball plus the three
  sensor bodies (capsules along the closed directions of W's axes); their tips touch the ball
  on purpose, so the first ``SENSOR_TIP_MM`` beyond the ball are not an obstacle;
- the **table plane** the fixture stands on (``z_base`` below its bottom is solid);
- the **robot base** column (axis 1, up to the shoulder) for the rod and the wrist.

A body collides when its clearance to an obstacle is below ``margin_mm``. Capsule-box
distances are exact: the distance from a point moving along a segment to a convex box is a
convex function of the segment parameter, minimised by golden-section search to 1e-9 of the
segment length.

Dynamic checks are sampled: a move is checked at ``samples`` evenly spaced joint (or
Cartesian) positions; the sample spacing is documented by the caller (``DEFAULT_SAMPLES``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from multical.kinematics.mdh import chain
from multical.kinematics.transforms import apply_T, inv_T
from multical.robots.rod import Rod

Array = NDArray[np.float64]

DEVICE_HEIGHT_MM = 80.0
"""Height of the datum point (ball centre) above the fixture's top plate, mm."""
SENSOR_TIP_MM = 15.0
"""Length of a sensor's tip region beyond the ball surface that touches the ball by design."""
BALL_RADIUS_MM = 15.0
DEFAULT_SAMPLES = 16
BODY_NAMES = ("upper arm", "forearm", "wrist", "rod l1", "rod l2")
OBSTACLE_NAMES = ("fixture", "device block", "sensors", "table", "robot base")


@dataclass(frozen=True)
class Cell:
    """Fixed geometry of a measuring cell (everything in mm).

    T_base_W : (4, 4) device frame W (datum of mounting position 1) in the base frame;
    fixture_W_mm : (p, 3) datum points of the mounting positions in W;
    open_octant_W : (3,) signs (+1 / -1) of the open 1/8 sphere in W: rod end axes d with
        ``d * open_octant_W > 0`` componentwise; the sensors sit on the other sides;
    fixture_box_W_mm : (2, 3) lower and upper corner of the fixture body in W (default: the
        paper's 300 x 500 x 151 mm fixture under the datum points, see module doc);
    link_radii_mm : (3,) capsule radii of the upper arm, forearm and wrist;
    rod_radius_mm, ball_radius_mm : the rod pipe and ball; base_radius_mm : axis 1 column;
    margin_mm : the clearance every body must keep;
    table_z_mm : height of the table plane in the base frame (default: the fixture's bottom).
    """

    T_base_W: Array
    fixture_W_mm: Array
    open_octant_W: Array = field(default_factory=lambda: np.array([-1.0, 1.0, 1.0]))
    fixture_box_W_mm: Array | None = None
    link_radii_mm: tuple[float, float, float] = (90.0, 70.0, 60.0)
    rod_radius_mm: float = 12.0
    ball_radius_mm: float = BALL_RADIUS_MM
    base_radius_mm: float = 140.0
    sensor_radius_mm: float = 12.0
    sensor_length_mm: float = 110.0
    device_block_mm: float = 110.0
    margin_mm: float = 10.0
    table_z_mm: float | None = None

    def __post_init__(self) -> None:
        T = np.asarray(self.T_base_W, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f"T_base_W has shape {T.shape}; expected (4, 4)")
        P = np.asarray(self.fixture_W_mm, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3:
            raise ValueError(f"fixture_W_mm has shape {P.shape}; expected (p, 3) datums in mm")
        s = np.sign(np.asarray(self.open_octant_W, dtype=float))
        if s.shape != (3,) or np.any(s == 0):
            raise ValueError("open_octant_W: give three signs, e.g. (-1, 1, 1)")
        object.__setattr__(self, "T_base_W", T)
        object.__setattr__(self, "fixture_W_mm", P)
        object.__setattr__(self, "open_octant_W", s)
        if self.fixture_box_W_mm is None:
            lo, hi = P.min(axis=0), P.max(axis=0)
            cx, cy = (lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2
            top = lo[2] - DEVICE_HEIGHT_MM
            box = np.array([[cx - 150.0, cy - 250.0, top - 151.0], [cx + 150.0, cy + 250.0, top]])
            object.__setattr__(self, "fixture_box_W_mm", box)
        else:
            object.__setattr__(self, "fixture_box_W_mm", np.asarray(self.fixture_box_W_mm, float))

    @property
    def table_z_base_mm(self) -> float:
        """Height of the table plane (default: the fixture's bottom) in the base frame, mm."""
        if self.table_z_mm is not None:
            return float(self.table_z_mm)
        box = np.asarray(self.fixture_box_W_mm)
        corners = np.array([[x, y, box[0, 2]] for x in box[:, 0] for y in box[:, 1]])
        return float(apply_T(self.T_base_W, corners)[:, 2].min())

    def datum_base_mm(self, position: int) -> Array:
        """(3,) datum point of mounting ``position`` (0-based) in the base frame, mm."""
        return np.asarray(apply_T(self.T_base_W, self.fixture_W_mm[position]))


def robot_capsules(
    tcp_mdh: Array, rod: Rod, q_rad: Array, cell: Cell
) -> tuple[Array, Array, Array]:
    """The moving capsules (``BODY_NAMES``) of configurations q_rad (n, 6), base frame.

    tcp_mdh : (6, 5) TCP model (rod folded in). Returns segment starts (n, 5, 3) and ends
    (n, 5, 3) in mm, and radii (5,) mm.
    """
    fr = chain(tcp_mdh, q_rad).frames  # (7, 3, n, 4)
    o = np.transpose(fr[..., 3], (2, 0, 1))  # (n, 7, 3) frame origins
    z1 = fr[1, :, :, 2].T
    R6 = np.transpose(fr[6, :, :, :3], (1, 0, 2))  # (n, 3, 3)
    shoulder = o[:, 1] + tcp_mdh[1, 1] * z1  # after the shoulder offset d2 along z1
    ball = o[:, 6]
    flange = ball - R6 @ rod.tcp_flange_mm
    bend = flange + rod.l1_mm * R6[:, :, 2]
    to_bend = bend - ball
    length = np.linalg.norm(to_bend, axis=1, keepdims=True)
    skip = cell.ball_radius_mm + 5.0  # the ball and its holder touch the sensors by design
    rod_start = ball + to_bend * np.minimum(skip / np.maximum(length, 1e-9), 1.0)
    a = np.stack([shoulder, o[:, 3], o[:, 4], flange, bend], axis=1)
    b = np.stack([o[:, 2], o[:, 4], flange, bend, rod_start], axis=1)
    r = np.array([*cell.link_radii_mm, cell.rod_radius_mm, cell.rod_radius_mm])
    return a, b, r


def segment_segment_distance(p0: Array, p1: Array, q0: Array, q1: Array) -> Array:
    """Distance between segments p0-p1 and q0-q1, all (..., 3) in mm -> (...,) mm."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.sum(d1 * d1, -1)
    e = np.sum(d2 * d2, -1)
    f = np.sum(d2 * r, -1)
    c = np.sum(d1 * r, -1)
    b = np.sum(d1 * d2, -1)
    den = a * e - b * b
    tiny = 1e-12
    s = np.where(
        den > tiny * np.maximum(a * e, tiny), (b * f - c * e) / np.where(den > 0, den, 1), 0
    )
    s = np.clip(s, 0.0, 1.0)
    t = np.where(e > tiny, (b * s + f) / np.where(e > tiny, e, 1), 0.0)
    # t outside [0, 1]: clamp and recompute s.
    t_c = np.clip(t, 0.0, 1.0)
    s = np.where(t != t_c, np.clip((b * t_c - c) / np.where(a > tiny, a, 1), 0.0, 1.0), s)
    s = np.where(a > tiny, s, 0.0)
    diff = (p0 + s[..., None] * d1) - (q0 + t_c[..., None] * d2)
    return np.asarray(np.linalg.norm(diff, axis=-1))


def point_box_distance(p: Array, lo: Array, hi: Array) -> Array:
    """Distance (..., ) mm from points p (..., 3) to the axis-aligned box [lo, hi]; 0 inside."""
    d = np.maximum(np.maximum(lo - p, p - hi), 0.0)
    return np.asarray(np.linalg.norm(d, axis=-1))


def segment_box_distance(p0: Array, p1: Array, lo: Array, hi: Array, iterations: int = 45) -> Array:
    """Exact distance from segments p0-p1 (..., 3) to the box [lo, hi] (golden section), mm."""
    g = (np.sqrt(5.0) - 1.0) / 2.0
    shape = p0.shape[:-1]
    a, b = np.zeros(shape), np.ones(shape)
    d = p1 - p0

    def f(t: Array) -> Array:
        return point_box_distance(p0 + t[..., None] * d, lo, hi)

    x1, x2 = b - g * (b - a), a + g * (b - a)
    f1, f2 = f(x1), f(x2)
    for _ in range(iterations):
        left = f1 <= f2  # the minimum lies in [a, x2]
        b = np.where(left, x2, b)
        a = np.where(left, a, x1)
        new_x1 = np.where(left, b - g * (b - a), x2)
        new_x2 = np.where(left, x1, a + g * (b - a))
        fx = f(np.where(left, new_x1, new_x2))
        f1, f2 = np.where(left, fx, f2), np.where(left, f1, fx)
        x1, x2 = new_x1, new_x2
    ends = np.minimum(f(np.zeros(shape)), f(np.ones(shape)))
    return np.asarray(np.minimum(np.minimum(f1, f2), ends))


def clearances(
    tcp_mdh: Array, rod: Rod, q_rad: Array, position: NDArray[np.int64], cell: Cell
) -> Array:
    """Clearance (n, 5 bodies, 5 obstacles) in mm, ``BODY_NAMES`` x ``OBSTACLE_NAMES``.

    q_rad : (n, 6) joints, rad; position : (n,) 0-based mounting position of the device.
    Negative values are penetration depths (for boxes: 0 minus the radius at most).
    """
    q = np.atleast_2d(np.asarray(q_rad, dtype=float))
    pos = np.broadcast_to(np.asarray(position, dtype=np.int64), (len(q),))
    a, b, r = robot_capsules(tcp_mdh, rod, q, cell)
    T_W_base = inv_T(cell.T_base_W)
    aW, bW = apply_T(T_W_base, a), apply_T(T_W_base, b)
    out = np.full((len(q), 5, 5), np.inf)
    box = np.asarray(cell.fixture_box_W_mm)
    out[:, :, 0] = segment_box_distance(aW, bW, box[0], box[1]) - r
    # The device block sits in the closed octant behind the datum of the current mounting.
    s = cell.open_octant_W
    P = cell.fixture_W_mm[pos][:, None, :]  # (n, 1, 3)
    near = P - s * (cell.ball_radius_mm + SENSOR_TIP_MM)
    far = P - s * (cell.ball_radius_mm + SENSOR_TIP_MM + cell.device_block_mm)
    out[:, :, 1] = segment_box_distance(aW, bW, np.minimum(near, far), np.maximum(near, far)) - r
    sensor = np.full((len(q), 5), np.inf)
    for k in range(3):
        e = np.zeros(3)
        e[k] = -s[k]
        s0 = P + e * (cell.ball_radius_mm + SENSOR_TIP_MM)
        s1 = P + e * (cell.ball_radius_mm + SENSOR_TIP_MM + cell.sensor_length_mm)
        dist = segment_segment_distance(
            aW, bW, np.broadcast_to(s0, aW.shape), np.broadcast_to(s1, aW.shape)
        )
        sensor = np.minimum(sensor, dist - r - cell.sensor_radius_mm)
    out[:, :, 2] = sensor
    out[:, :, 3] = np.minimum(a[..., 2], b[..., 2]) - r - cell.table_z_base_mm
    base0 = np.zeros_like(a)
    base1 = np.zeros_like(a)
    base1[..., 2] = tcp_mdh[0, 1]
    base = segment_segment_distance(a, b, base0, base1) - r - cell.base_radius_mm
    base[:, :2] = np.inf  # the upper arm and forearm are mounted on it
    out[:, :, 4] = base
    return out


def collision_free(
    tcp_mdh: Array, rod: Rod, q_rad: Array, position: NDArray[np.int64], cell: Cell
) -> NDArray[np.bool_]:
    """(n,) True where every body keeps ``cell.margin_mm`` from every obstacle."""
    c = clearances(tcp_mdh, rod, q_rad, position, cell)
    return np.asarray(c.reshape(len(c), -1).min(axis=1) >= cell.margin_mm)


def joint_move_free(
    tcp_mdh: Array,
    rod: Rod,
    q_from_rad: Array,
    q_to_rad: Array,
    position: NDArray[np.int64],
    cell: Cell,
    samples: int = DEFAULT_SAMPLES,
) -> NDArray[np.bool_]:
    """(n,) True where the joint-interpolated moves q_from -> q_to (n, 6) stay collision-free
    at ``samples`` interior points (the end points are checked too)."""
    qa = np.atleast_2d(q_from_rad)
    qb = np.atleast_2d(q_to_rad)
    n = len(qa)
    s = np.linspace(0.0, 1.0, samples + 2)
    qs = qa[:, None, :] + s[None, :, None] * (qb - qa)[:, None, :]  # (n, k, 6)
    pos = np.repeat(np.broadcast_to(np.asarray(position, np.int64), (n,)), len(s))
    ok = collision_free(tcp_mdh, rod, qs.reshape(-1, 6), pos, cell)
    return np.asarray(ok.reshape(n, len(s)).all(axis=1))
