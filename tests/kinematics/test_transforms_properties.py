"""Property tests for multical.kinematics.transforms over batch shapes (), (3,), (2, 4)."""

from __future__ import annotations

import numpy as np
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from multical.kinematics.transforms import (
    apply_T,
    exp_so3,
    from_rpy_rad,
    inv_T,
    kabsch,
    log_so3,
    make_T,
    nearest_rotation,
    rot_x,
    rot_y,
    rot_z,
    skew,
)

SETTINGS = settings(max_examples=100, deadline=None)
_U = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
BATCH_SHAPES = st.sampled_from([(), (3,), (2, 4)])
TOL = 1e-9


def floats(bound: float) -> st.SearchStrategy[float]:
    return st.floats(-bound, bound, allow_nan=False, allow_infinity=False)


def batch_arrays(shape_tail: tuple[int, ...], bound: float):
    """(batch shape, array of shape batch + shape_tail) pairs."""
    return BATCH_SHAPES.flatmap(
        lambda b: st.tuples(st.just(b), arrays(np.float64, b + shape_tail, elements=floats(bound)))
    )


@st.composite
def rotation_vectors(draw, min_angle: float, max_angle: float):
    """(batch shape, w (..., 3)) with |w| in [min_angle, max_angle]."""
    b = draw(BATCH_SHAPES)
    axis = draw(arrays(np.float64, (*b, 3), elements=floats(1.0)))
    norm = np.linalg.norm(axis, axis=-1, keepdims=True)
    assume(np.all(norm > 1e-3))
    angle = draw(arrays(np.float64, (*b, 1), elements=st.floats(min_angle, max_angle)))
    return b, axis / norm * angle


@st.composite
def rigid_transforms(draw, batch: tuple[int, ...] | None = None):
    b = draw(BATCH_SHAPES) if batch is None else batch
    w = draw(arrays(np.float64, (*b, 3), elements=floats(4.0)))
    t = draw(arrays(np.float64, (*b, 3), elements=floats(2000.0)))
    return make_T(exp_so3(w), t)


def assert_rotation(R: np.ndarray, batch: tuple[int, ...]) -> None:
    assert R.shape == (*batch, 3, 3)
    eye = np.broadcast_to(np.eye(3), R.shape)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), eye, rtol=0, atol=TOL)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, rtol=0, atol=TOL)


# --- rotations -------------------------------------------------------------------------------


@SETTINGS
@given(batch_arrays((), 20.0))
def test_axis_rotations_are_rotations_fixing_their_axis(case):
    b, angle = case
    for rot, axis in ((rot_x, 0), (rot_y, 1), (rot_z, 2)):
        R = rot(angle)
        assert_rotation(R, b)
        e = np.eye(3)[axis]
        np.testing.assert_allclose(R @ e, np.broadcast_to(e, (*b, 3)), rtol=0, atol=TOL)
        # Right-handed: the same matrix as the rotation vector angle * e.
        np.testing.assert_allclose(R, exp_so3(angle[..., None] * e), rtol=0, atol=TOL)


@SETTINGS
@given(batch_arrays((3,), 20.0))
def test_exp_so3_is_rotation_fixing_its_axis(case):
    b, w = case
    R = exp_so3(w)
    assert_rotation(R, b)
    np.testing.assert_allclose(np.einsum("...ij,...j->...i", R, w), w, rtol=0, atol=1e-8)


@SETTINGS
@given(batch_arrays((3,), 10.0))
def test_exp_so3_matches_scipy(case):
    b, w = case
    ref = Rotation.from_rotvec(w.reshape(-1, 3)).as_matrix().reshape(*b, 3, 3)
    np.testing.assert_allclose(exp_so3(w), ref, rtol=0, atol=TOL)


@SETTINGS
@given(batch_arrays((3,), 10.0))
def test_from_rpy_is_fixed_axes_xyz(case):
    b, rpy = case
    R = from_rpy_rad(rpy)
    assert_rotation(R, b)
    ref = Rotation.from_euler("xyz", rpy.reshape(-1, 3)).as_matrix().reshape(*b, 3, 3)
    np.testing.assert_allclose(R, ref, rtol=0, atol=TOL)
    expected = rot_z(rpy[..., 2]) @ rot_y(rpy[..., 1]) @ rot_x(rpy[..., 0])
    np.testing.assert_allclose(R, expected, rtol=0, atol=TOL)


@SETTINGS
@given(rotation_vectors(0.0, np.pi - 1e-3))
def test_log_inverts_exp_below_pi(case):
    # 1e-8 rather than TOL: up to pi - 1e-3 the arccos angle costs ~eps / (pi - |w|)^2.
    _, w = case
    np.testing.assert_allclose(log_so3(exp_so3(w)), w, rtol=0, atol=1e-8)


@SETTINGS
@given(rotation_vectors(0.0, 1e-6))
def test_log_inverts_exp_for_tiny_angles(case):
    _, w = case
    np.testing.assert_allclose(log_so3(exp_so3(w)), w, rtol=0, atol=1e-15)


@SETTINGS
@given(rotation_vectors(np.pi - 1e-3, np.pi))
@example(((), (np.pi - 1e-4) * _U))
@example(((), (np.pi - 1e-5) * _U))
@example(((), (np.pi - 1e-6) * _U))
@example(((), np.pi * _U))
def test_exp_inverts_log_near_pi(case):
    # log is well conditioned here (|d log| <= pi / 2 off the cut at pi): exp(log(R)) must
    # give R back to near machine precision; TOL is generous.
    _, w = case
    R = exp_so3(w)
    w_back = log_so3(R)
    assert np.all(np.linalg.norm(w_back, axis=-1) <= np.pi + 1e-12)
    np.testing.assert_allclose(exp_so3(w_back), R, rtol=0, atol=TOL)


@SETTINGS
@given(BATCH_SHAPES.flatmap(lambda b: st.tuples(st.just(b), rigid_transforms(b))))
def test_exp_inverts_log_for_any_rotation(case):
    _, T = case
    R = T[..., :3, :3]
    w = log_so3(R)
    assert np.all(np.linalg.norm(w, axis=-1) <= np.pi + 1e-12)
    np.testing.assert_allclose(exp_so3(w), R, rtol=0, atol=1e-8)


@SETTINGS
@given(batch_arrays((2, 3), 1000.0))
def test_skew_is_cross_product(case):
    _, vw = case
    v, w = vw[..., 0, :], vw[..., 1, :]
    S = skew(v)
    assert S.shape == (*v.shape, 3)
    np.testing.assert_allclose(S, -np.swapaxes(S, -1, -2), rtol=0, atol=0)
    np.testing.assert_allclose(
        np.einsum("...ij,...j->...i", S, w), np.cross(v, w), rtol=0, atol=1e-9
    )


# --- homogeneous transforms ------------------------------------------------------------------


@SETTINGS
@given(rigid_transforms())
def test_inv_T_is_inverse(T):
    eye = np.broadcast_to(np.eye(4), T.shape)
    Ti = inv_T(T)
    assert Ti.shape == T.shape
    np.testing.assert_allclose(Ti @ T, eye, rtol=0, atol=1e-9)
    np.testing.assert_allclose(T @ Ti, eye, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(
        Ti[..., 3, :], np.broadcast_to([0.0, 0.0, 0.0, 1.0], T.shape[:-1])
    )


@SETTINGS
@given(
    BATCH_SHAPES.flatmap(
        lambda b: st.tuples(
            rigid_transforms(b),
            rigid_transforms(b),
            arrays(np.float64, (*b, 3), elements=floats(2000.0)),
        )
    )
)
def test_apply_T_composes(case):
    A, B, p = case
    np.testing.assert_allclose(apply_T(A @ B, p), apply_T(A, apply_T(B, p)), rtol=0, atol=1e-8)
    # apply_T(T, p) is T @ [p, 1].
    hom = np.einsum("...ij,...j->...i", A, np.concatenate([p, np.ones((*p.shape[:-1], 1))], -1))
    np.testing.assert_allclose(apply_T(A, p), hom[..., :3], rtol=0, atol=1e-9)
    # inv_T undoes apply_T.
    np.testing.assert_allclose(apply_T(inv_T(A), apply_T(A, p)), p, rtol=0, atol=1e-8)


@SETTINGS
@given(rigid_transforms())
def test_make_T_round_trip(T):
    R, t = T[..., :3, :3], T[..., :3, 3]
    np.testing.assert_array_equal(make_T(R, t), T)


# --- registration and projection -------------------------------------------------------------


@st.composite
def point_sets(draw):
    n = draw(st.integers(3, 12))
    p = draw(arrays(np.float64, (n, 3), elements=floats(1000.0)))
    sv = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
    assume(sv[1] > 10.0)  # non-collinear, with margin
    return p


@SETTINGS
@given(point_sets(), rigid_transforms(()))
def test_kabsch_recovers_rigid_transform(p, T):
    T_est = kabsch(p, apply_T(T, p))
    assert T_est.shape == (4, 4)
    np.testing.assert_allclose(T_est, T, rtol=0, atol=1e-8)


@SETTINGS
@given(point_sets(), rigid_transforms(()), st.data())
def test_kabsch_recovers_rigid_transform_with_weights(p, T, data):
    w = data.draw(arrays(np.float64, (len(p),), elements=st.floats(0.1, 10.0)))
    T_est = kabsch(p, apply_T(T, p), weights=w)
    np.testing.assert_allclose(T_est, T, rtol=0, atol=1e-8)


@SETTINGS
@given(rigid_transforms())
def test_nearest_rotation_of_rotation_is_identity_map(T):
    R = T[..., :3, :3]
    np.testing.assert_allclose(nearest_rotation(R), R, rtol=0, atol=1e-12)


@SETTINGS
@given(
    BATCH_SHAPES.flatmap(
        lambda b: st.tuples(
            st.just(b),
            rigid_transforms(b),
            arrays(np.float64, (*b, 3, 3), elements=floats(0.1)),
        )
    )
)
def test_nearest_rotation_of_perturbed_rotation(case):
    b, T, noise = case
    R = T[..., :3, :3]
    M = R + noise
    N = nearest_rotation(M)
    assert_rotation(N, b)
    # At least as close to M as the rotation M was perturbed from.
    dist_N = np.linalg.norm(M - N, axis=(-2, -1))
    dist_R = np.linalg.norm(M - R, axis=(-2, -1))
    assert np.all(dist_N <= dist_R + 1e-12)
    # For det(M) > 0 it is the polar factor (M M^T)^(-1/2) M.
    evals, evecs = np.linalg.eigh(M @ np.swapaxes(M, -1, -2))
    inv_sqrt = evecs @ (evecs.swapaxes(-1, -2) / np.sqrt(evals)[..., None])
    np.testing.assert_allclose(N, inv_sqrt @ M, rtol=0, atol=1e-9)


@SETTINGS
@given(batch_arrays((3, 3), 10.0))
def test_nearest_rotation_of_any_matrix_is_rotation(case):
    b, M = case  # rank-deficient and zero matrices included: the SVD form stays defined
    assert_rotation(nearest_rotation(M), b)
