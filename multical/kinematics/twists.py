"""Fused TCP + parameter Jacobian for the solver's small batches (tens of configurations).

At n = 40 configurations every numpy call costs its ~1-3 us of overhead and almost nothing of
arithmetic, so this module makes as few calls as it can, for a fixed set of joint angles that
is evaluated many times (one identification):

- **Static links.** ``T_{i-1,i}(q) = Rz(q_i) S_i`` with the static part ``S_i = Rz(theta_i)
  Tz(d_i) Tx(a_i) Rx(alpha_i) Ry(beta_i)``. The joint turn ``Rz(q_i)`` is fixed for the
  whole identification (a complex phase ``exp(-i q)``, set once with the joints); every S_i
  (and the twists below) of all links comes from one GEMM of the products of ``(1, cos,
  sin)`` of theta, alpha, beta (and a, d) with a constant matrix of signs.
- **Walk.** Frames are stored component-major (row component, configuration, column x y z
  origin) as in :mod:`multical.kinematics.mdh`; per link one complex multiply (the joint turn,
  in place) and one GEMM over all configurations (the static part): two calls per link.
- **Jacobian.** The derivative of the TCP by each MDH parameter of link i is a *constant
  twist* (omega, v) in the link's joint frame ``J_i = T_base,i-1 Rz(q_i)`` (the frame the
  walk leaves behind): ``dp = (R_J omega) x (p - o_J) + R_J v`` in the base frame. So for every
  configuration ``dp/dparams = [ [R_J]_cols x (p - o_J) | R_J ] Tw`` with Tw (6N, k) the
  block matrix of the selected parameters' twists: a handful of broadcast calls for all links
  and one GEMM that writes the selected columns straight into the solver's (3n, k) layout.

The buffers and their views cost more to make (~40 us) than an evaluation: a solve takes a
:class:`SmallBatch` from a per-thread pool (:func:`small_batch`) and gives it back
(:func:`release`) for the next identification of the same shape. This is the library's FK for
the identification, :mod:`multical.kinematics.mdh`'s frame walk the one for everything else
(every link frame, joints that change every call): ``bench/fk_solver.py`` measures the two
(and the former point walk) for both uses in one run; ``tests/kinematics/test_twists.py``
checks that they agree.

Twists in the joint frame J (c the point ``Rz(theta) (a, 0, d)``, origin of frame i):
theta: omega = z; d: v = z; a: v = Rz(theta) x; alpha: omega = Rz(theta) x through c;
beta: omega = Rz(theta) Rx(alpha) y through c (Ry comes last, so frame i's own y axis);
a turn about omega through c has ``v = -omega x c``.
"""

from __future__ import annotations

import threading
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

# Products P[t, u, w] = Theta[t] * Alpha[u] * Beta[w] of
# Theta = (1, c_theta, s_theta, d, d c_theta, d s_theta, a, a c_theta, a s_theta),
# Alpha = (1, c_alpha, s_alpha), Beta = (1, c_beta, s_beta).
_ONE, _CT, _ST, _D, _DCT, _DST, _A, _ACT, _AST = range(9)

_STATIC: dict[tuple[int, int], list[tuple[float, int, int, int]]] = {
    # S = Rz(theta) Tz(d) Tx(a) Rx(alpha) Ry(beta), entry (row, column): signed products
    (0, 0): [(1, _CT, 0, 1), (-1, _ST, 2, 2)],
    (0, 1): [(-1, _ST, 1, 0)],
    (0, 2): [(1, _CT, 0, 2), (1, _ST, 2, 1)],
    (0, 3): [(1, _ACT, 0, 0)],
    (1, 0): [(1, _ST, 0, 1), (1, _CT, 2, 2)],
    (1, 1): [(1, _CT, 1, 0)],
    (1, 2): [(1, _ST, 0, 2), (-1, _CT, 2, 1)],
    (1, 3): [(1, _AST, 0, 0)],
    (2, 0): [(-1, _ONE, 1, 2)],
    (2, 1): [(1, _ONE, 2, 0)],
    (2, 2): [(1, _ONE, 1, 1)],
    (2, 3): [(1, _D, 0, 0)],
    (3, 3): [(1, _ONE, 0, 0)],
}
_TWIST: dict[tuple[int, int], list[tuple[float, int, int, int]]] = {
    # rows omega_x, omega_y, omega_z, v_x, v_y, v_z; columns theta, d, a, alpha, beta
    (2, 0): [(1, _ONE, 0, 0)],
    (5, 1): [(1, _ONE, 0, 0)],
    (3, 2): [(1, _CT, 0, 0)],
    (4, 2): [(1, _ST, 0, 0)],
    (0, 3): [(1, _CT, 0, 0)],
    (1, 3): [(1, _ST, 0, 0)],
    (3, 3): [(-1, _DST, 0, 0)],
    (4, 3): [(1, _DCT, 0, 0)],
    (0, 4): [(-1, _ST, 1, 0)],
    (1, 4): [(1, _CT, 1, 0)],
    (2, 4): [(1, _ONE, 2, 0)],
    (3, 4): [(-1, _DCT, 1, 0), (1, _AST, 2, 0)],
    (4, 4): [(-1, _ACT, 2, 0), (-1, _DST, 1, 0)],
    (5, 4): [(1, _A, 1, 0)],
}


def _sign_matrix() -> Array:
    """(81, 16 + 30): products -> static matrix entries (row-major 4x4), then twists (6x5)."""
    W = np.zeros((9, 3, 3, 46))
    for (r, c), terms in _STATIC.items():
        for sign, t, u, w in terms:
            W[t, u, w, 4 * r + c] = sign
    for (r, c), terms in _TWIST.items():
        for sign, t, u, w in terms:
            W[t, u, w, 16 + 5 * r + c] = sign
    return W.reshape(81, 46)


_W = _sign_matrix()
_ROWS = 5
"""Frames keep their row components cyclically extended, x y z x y: rows 1:4 and 2:5 are the
components r + 1 and r + 2 of the cross product ``(u x d)_r = u_{r+1} d_{r+2} - u_{r+2}
d_{r+1}``, as slices (the walk's GEMM computes the two extra rows for nearly nothing)."""


@lru_cache(maxsize=64)
def _twist_indices(N: int, columns: bytes) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Flat indices: Tw (6N, k) entries <- G (N, 46) entries, for the parameter columns."""
    cols = np.frombuffer(columns, dtype=np.int64)
    k = len(cols)
    link, col = np.divmod(cols, 5)
    rows = np.arange(6)[:, None]
    dst = ((6 * link[None, :] + rows) * k + np.arange(k)).ravel()
    src = (link[None, :] * 46 + 16 + 5 * rows + col[None, :]).ravel()
    return dst, src


_pool = threading.local()
"""Per thread, the released :class:`SmallBatch` of each (n, N, columns): an identification's
buffers serve the next one of the same shape (a solve takes one and gives it back)."""


def small_batch(q_rad: Array, columns: NDArray[np.int64]) -> SmallBatch:
    """A :class:`SmallBatch` for q_rad (n, N) and the parameter columns, from this thread's
    released ones if it has one of that shape (see :func:`release`), else a new one."""
    q = np.asarray(q_rad, dtype=float)
    n, N = q.shape
    cols = np.asarray(columns, dtype=np.int64)
    free: dict[tuple[int, int, bytes], SmallBatch] | None = getattr(_pool, "free", None)
    found = None if free is None else free.pop((n, N, cols.tobytes()), None)
    return (found or SmallBatch(n, N, cols)).set_joints(q)


_POOL_SHAPES = 4
"""Released batches kept per thread (one per shape)."""
_POOL_MAX_CONFIGURATIONS = 2000
"""Larger batches are not kept (~3 KB of buffers per configuration with 6 links): the pool is
for the many small identifications, not to hold a large session's memory."""


def release(batch: SmallBatch) -> None:
    """Give ``batch`` back to this thread's pool: the caller must not use it any more."""
    free = getattr(_pool, "free", None)
    if free is None:
        free = _pool.free = {}
    if batch.n <= _POOL_MAX_CONFIGURATIONS and (batch.key in free or len(free) < _POOL_SHAPES):
        free[batch.key] = batch


_XY0 = np.array([1.0, 1j, 0.0, 1.0, 1j])[:, None]
_ZO0 = np.array([0.0, 0.0, 1.0, 0.0, 0.0])[:, None]


class SmallBatch:
    """FK and TCP Jacobian of one set of joint angles q (n, N), rad, for any MDH table of N
    links, reusing its buffers between evaluations (an identification evaluates one q many
    times). ``columns`` (k,) are the flattened MDH parameters (``5 * link + column``) whose
    Jacobian columns :meth:`tcp_jacobian` writes, in that order. Set the joints with
    :meth:`set_joints` (or take one from :func:`small_batch`) before evaluating.
    """

    def __init__(self, n: int, N: int, columns: NDArray[np.int64]) -> None:
        self.n, self.N = n, N
        cols = np.asarray(columns, dtype=np.int64)
        k = self.k = len(cols)
        self.key = (n, N, cols.tobytes())
        # Frames (N + 1, 5 rows, n, 4 columns x y z origin): after the walk slot i < N holds
        # link i + 1's joint frame T_base,i Rz(q_{i+1}), slot N the TCP frame. Slot 0 is
        # Rz(q_1), set with the joints.
        self.frames = np.empty((N + 1, _ROWS, n, 4))
        fc = self.frames.view(np.complex128)  # (N + 1, 5, n, 2): x + i y, z + i origin
        fc[0, :, :, 1] = _ZO0  # z axis, origin 0
        self._xy0 = fc[0, :, :, 0]
        self._turn = turn = np.empty((N, n), dtype=np.complex128)  # exp(-i q): turns x + i y
        self._turn_re, self._turn_im = turn.real, turn.imag
        flat = self.frames.reshape(N + 1, _ROWS * n, 4)
        self._G = np.empty((N, 46))  # per link: static matrix (4x4, contiguous), twists (6x5)
        self._static = self._G[:, :16].reshape(N, 4, 4)
        # (source frame, static matrix, destination frame, destination's x + i y, its turn)
        self._steps = [
            (flat[i], self._static[i], flat[i + 1], fc[i + 1, :, :, 0], turn[i + 1])
            for i in range(N - 1)
        ]
        self._last = (flat[N - 1], self._static[N - 1], flat[N])
        # Products: trig[link, parameter, (1, cos, sin)] (d and a get meaningless entries);
        # theta as in the module's list.
        trig = np.ones((N, 5, 3))
        self._cos, self._sin = trig[:, :, 1], trig[:, :, 2]
        self._theta = np.empty((N, 9))
        self._theta[:, 0] = 1.0
        self._theta_cs, self._theta_cs_src = self._theta[:, 1:3], trig[:, 0, 1:]
        self._theta_head = self._theta[:, None, 0:3]
        self._da = self._theta[:, 3:].reshape(N, 2, 3)  # (d, a) x (1, c_theta, s_theta)
        self._theta_b = self._theta[:, :, None, None]
        self._alpha_b = trig[:, 3, None, :, None]
        self._beta_b = trig[:, 4, None, None, :]
        self._P = np.empty((N, 9, 3, 3))
        self._P2 = self._P.reshape(N, 81)
        # Tw (6N, k): the selected twists, block by link, gathered from G.
        self._tw = np.zeros((6 * N, k))
        self._tw_flat = self._tw.reshape(-1)
        self._tw_dst, self._tw_src = _twist_indices(N, cols.tobytes())
        self._G_flat = self._G.reshape(-1)
        # M (N, 6, n, 3) [link, twist row, configuration, component]: [R_J cols x d | R_J];
        # as (6N, 3n) its transpose times Tw is the Jacobian, rows config-major.
        self._M = np.empty((N, 6, n, 3))
        self._M_cross = self._M[:, :3].transpose(0, 3, 1, 2)  # (N, r, c, n)
        self._M_rot = self._M[:, 3:].transpose(0, 3, 1, 2)
        self._M2T = self._M.reshape(6 * N, 3 * n).T
        joint_t = self.frames[:N, :, :, :3].transpose(0, 1, 3, 2)  # (N, 5 rows, 3 cols, n)
        self._rot = joint_t[:, 0:3]
        self._u1, self._u2 = joint_t[:, 1:4], joint_t[:, 2:5]
        self._origins = self.frames[:N, :, :, 3]  # (N, 5, n)
        self._tcp_ext = self.frames[N, :, :, 3]  # (5, n)
        self._tcp = self.frames[N, 0:3, :, 3].T  # (n, 3)
        self._d = np.empty((N, _ROWS, n))  # p - o_J
        self._d1, self._d2 = self._d[:, 1:4, None, :], self._d[:, 2:5, None, :]
        self._x = np.empty((N, 3, 3, n))
        self._y = np.empty((N, 3, 3, n))

    def set_joints(self, q_rad: Array) -> SmallBatch:
        """Evaluate at the joint angles q_rad (n, N), rad, from now on."""
        qt = np.asarray(q_rad, dtype=float).T
        if qt.shape != (self.N, self.n):
            raise ValueError(f"q_rad has shape {qt.T.shape}; expected ({self.n}, {self.N})")
        np.cos(qt, out=self._turn_re)
        np.sin(qt, out=self._turn_im)
        np.negative(self._turn_im, out=self._turn_im)
        np.multiply(_XY0, self._turn[0], out=self._xy0)
        return self

    def _statics(self, mdh: Array) -> None:
        """Static link matrices and twists of ``mdh`` (N, 5) into G: one GEMM of products."""
        np.cos(mdh, out=self._cos)
        np.sin(mdh, out=self._sin)
        np.copyto(self._theta_cs, self._theta_cs_src)
        np.multiply(mdh[:, 1:3, None], self._theta_head, out=self._da)
        np.multiply(self._theta_b, self._alpha_b, out=self._P)
        np.multiply(self._P, self._beta_b, out=self._P)
        np.dot(self._P2, _W, out=self._G)

    def tcp(self, mdh: Array) -> Array:
        """(n, 3) TCP in the base frame, mm, of the table mdh (N, 5) (mm, rad)."""
        self._statics(mdh)
        for src, static, dst, xy, turn in self._steps:
            np.dot(src, static, out=dst)
            np.multiply(xy, turn, out=xy)
        src, static, dst = self._last
        np.dot(src, static, out=dst)
        return self._tcp.copy()

    def tcp_jacobian(self, mdh: Array, out: Array) -> Array:
        """TCP (n, 3), mm, of mdh (N, 5); writes d TCP / d (selected parameters) into ``out``
        (3n, k): rows config-major (3 j + component), mm per mm or per rad."""
        tcp = self.tcp(mdh)
        np.subtract(self._tcp_ext, self._origins, out=self._d)
        np.multiply(self._u1, self._d2, out=self._x)
        np.multiply(self._u2, self._d1, out=self._y)
        np.subtract(self._x, self._y, out=self._M_cross)
        np.copyto(self._M_rot, self._rot)
        self._tw_flat[self._tw_dst] = self._G_flat[self._tw_src]
        np.matmul(self._M2T, self._tw, out=out)
        return tcp

    def joint_jacobian(self) -> Array:
        """(n, 3, N) d TCP / d q of the last :meth:`tcp_jacobian` (a joint turns as its theta:
        omega = z of the joint frame, the third cross-product column)."""
        return np.ascontiguousarray(self._M[:, 2].transpose(1, 2, 0))
