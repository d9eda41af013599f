"""torchhoi.rotations against SciPy's Rotation, closed forms, and torch.func."""
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from torch.func import jacfwd, jacrev, vmap

from torchhoi import rotations as rot

torch.manual_seed(0)
RNG = np.random.default_rng(0)
N = 64


def scipy_quat_wxyz(r: Rotation) -> np.ndarray:
    return np.roll(r.as_quat(), 1, axis=-1)  # SciPy is (x, y, z, w)


def same_quat(a: np.ndarray, b: np.ndarray, atol=1e-12) -> bool:
    return np.allclose(a, b, atol=atol) or np.allclose(a, -b, atol=atol) if a.ndim == 1 else \
        bool(np.all(np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1)) < atol))


@pytest.fixture
def random_rotations():
    r = Rotation.random(N, random_state=1)
    return r, torch.from_numpy(r.as_matrix()), torch.from_numpy(scipy_quat_wxyz(r))


@pytest.mark.parametrize("order", rot.EULER_ORDERS)
def test_euler_to_matrix_matches_scipy_intrinsic(order):
    angles = RNG.uniform(-math.pi, math.pi, size=(N, 3))
    expected = Rotation.from_euler(order, angles).as_matrix()
    got = rot.euler_to_matrix(torch.from_numpy(angles), order)
    np.testing.assert_allclose(got.numpy(), expected, atol=1e-13)
    q = rot.euler_to_quat(torch.from_numpy(angles), order).numpy()
    assert same_quat(q, scipy_quat_wxyz(Rotation.from_euler(order, angles)))


@pytest.mark.parametrize("order", rot.EULER_ORDERS)
def test_matrix_to_euler_inverts_and_matches_scipy(order, random_rotations):
    r, R, _ = random_rotations
    angles = rot.matrix_to_euler(R, order)
    np.testing.assert_allclose(angles.numpy(), r.as_euler(order), atol=1e-10)
    np.testing.assert_allclose(rot.euler_to_matrix(angles, order).numpy(), R.numpy(), atol=1e-12)
    assert (angles[:, 1].abs() <= math.pi / 2 + 1e-12).all()


@pytest.mark.parametrize("order", rot.EULER_ORDERS)
@pytest.mark.parametrize("middle", [math.pi / 2, -math.pi / 2])
def test_matrix_to_euler_at_gimbal_lock_reconstructs(order, middle):
    angles = torch.tensor([[0.3, middle, -0.7], [2.0, middle, 1.0]], dtype=torch.float64)
    R = rot.euler_to_matrix(angles, order)
    back = rot.matrix_to_euler(R, order)
    np.testing.assert_allclose(rot.euler_to_matrix(back, order).numpy(), R.numpy(), atol=1e-7)


def test_quaternion_matrix_conversions_match_scipy(random_rotations):
    r, R, q = random_rotations
    np.testing.assert_allclose(rot.quat_to_matrix(q).numpy(), R.numpy(), atol=1e-13)
    assert same_quat(rot.matrix_to_quat(R).numpy(), q.numpy())
    # near 180 degrees, where the naive trace formula loses all precision
    r180 = Rotation.from_rotvec(np.array([[math.pi - 1e-9, 0, 0], [0, 0, math.pi], [1, 1, 1]]) /
                                np.array([[1], [1], [math.sqrt(3) / math.pi]]))
    assert same_quat(rot.matrix_to_quat(torch.from_numpy(r180.as_matrix())).numpy(), scipy_quat_wxyz(r180))


def test_rotvec_conversions_match_scipy(random_rotations):
    r, R, q = random_rotations
    v = torch.from_numpy(r.as_rotvec())
    assert same_quat(rot.rotvec_to_quat(v).numpy(), q.numpy())
    np.testing.assert_allclose(rot.rotvec_to_matrix(v).numpy(), R.numpy(), atol=1e-13)
    np.testing.assert_allclose(rot.quat_to_rotvec(q).numpy(), r.as_rotvec(), atol=1e-12)
    np.testing.assert_allclose(rot.matrix_to_rotvec(R).numpy(), r.as_rotvec(), atol=1e-10)
    # small angles: the Taylor branch agrees with SciPy too
    small = torch.from_numpy(RNG.normal(size=(N, 3)) * 1e-5)
    rs = Rotation.from_rotvec(small.numpy())
    np.testing.assert_allclose(rot.rotvec_to_matrix(small).numpy(), rs.as_matrix(), atol=1e-15)
    np.testing.assert_allclose(rot.quat_to_rotvec(rot.rotvec_to_quat(small)).numpy(), small.numpy(), atol=1e-17)


def test_quaternion_algebra_matches_scipy(random_rotations):
    r, R, q = random_rotations
    r2 = Rotation.random(N, random_state=2)
    q2 = torch.from_numpy(scipy_quat_wxyz(r2))
    assert same_quat(rot.quat_mul(q, q2).numpy(), scipy_quat_wxyz(r * r2))
    assert same_quat(rot.quat_conjugate(q).numpy(), scipy_quat_wxyz(r.inv()))
    p = torch.from_numpy(RNG.normal(size=(N, 3)))
    np.testing.assert_allclose(rot.quat_rotate(q, p).numpy(), r.apply(p.numpy()), atol=1e-13)
    # broadcasting: one rotation, many points
    np.testing.assert_allclose(rot.quat_rotate(q[0], p).numpy(), r[0].apply(p.numpy()), atol=1e-13)
    np.testing.assert_allclose(rot.quat_mul(rot.quat_identity(N), q).numpy(), q.numpy())


def test_skew_and_unskew():
    a, b = torch.randn(5, 3, dtype=torch.float64), torch.randn(5, 3, dtype=torch.float64)
    torch.testing.assert_close((rot.skew(a) @ b[..., None]).squeeze(-1), torch.linalg.cross(a, b))
    torch.testing.assert_close(rot.unskew(rot.skew(a)), a)


def test_quat_integrate_constant_angular_velocity_is_exact():
    q0 = torch.from_numpy(scipy_quat_wxyz(Rotation.random(8, random_state=3)))
    w = torch.randn(8, 3, dtype=torch.float64) * 3
    dt = 0.37
    expected_world = Rotation.from_rotvec(w.numpy() * dt) * Rotation.from_quat(np.roll(q0.numpy(), -1, -1))
    assert same_quat(rot.quat_integrate(q0, w, dt).numpy(), scipy_quat_wxyz(expected_world))
    expected_body = Rotation.from_quat(np.roll(q0.numpy(), -1, -1)) * Rotation.from_rotvec(w.numpy() * dt)
    assert same_quat(rot.quat_integrate(q0, w, dt, frame="body").numpy(), scipy_quat_wxyz(expected_body))
    # many small steps compose to one big step (constant w)
    q = q0
    for _ in range(10):
        q = rot.quat_integrate(q, w, torch.tensor(dt / 10, dtype=torch.float64))
    assert same_quat(q.numpy(), rot.quat_integrate(q0, w, dt).numpy(), atol=1e-12)
    with pytest.raises(ValueError, match="frame"):
        rot.quat_integrate(q0, w, dt, frame="space")


def test_angular_velocity_from_matrix_derivative():
    w = torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64)
    R0 = torch.from_numpy(Rotation.random(random_state=4).as_matrix())

    def R_of_t(t):
        return rot.rotvec_to_matrix(w * t) @ R0  # turning at constant world angular velocity w

    t = torch.tensor(0.4, dtype=torch.float64)
    R_dot = jacfwd(R_of_t)(t)
    torch.testing.assert_close(rot.angular_velocity_from_matrices(R_of_t(t), R_dot), w)
    body = rot.angular_velocity_from_matrices(R_of_t(t), R_dot, frame="body")
    torch.testing.assert_close(R_of_t(t) @ body, w)


@pytest.mark.parametrize("fn", [rot.rotvec_to_quat, rot.rotvec_to_matrix,
                                lambda v: rot.quat_to_rotvec(rot.rotvec_to_quat(v))])
def test_gradients_are_finite_and_exact_at_zero_angle(fn):
    zero = torch.zeros(3, dtype=torch.float64)
    J = jacrev(fn)(zero)
    assert torch.isfinite(J).all()
    eps = 1e-6
    fd = torch.stack([(fn(zero + eps * e) - fn(zero - eps * e)) / (2 * eps) for e in torch.eye(3, dtype=torch.float64)], -1)
    torch.testing.assert_close(J, fd, atol=1e-9, rtol=0)


def test_quat_to_rotvec_gradient_at_identity_quaternion():
    J = jacrev(rot.quat_to_rotvec)(torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64))
    assert torch.isfinite(J).all()
    torch.testing.assert_close(J[:, 1:], 2 * torch.eye(3, dtype=torch.float64))


@pytest.mark.parametrize("order", ["ZYX", "ZXY"])
def test_jacrev_and_vmap_through_euler_and_quaternions(order):
    angles = torch.randn(16, 3, dtype=torch.float64)

    def f(a):
        q = rot.matrix_to_quat(rot.euler_to_matrix(a, order))
        return rot.quat_rotate(q, torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))

    batched = vmap(f)(angles)
    torch.testing.assert_close(batched, f(angles))
    J = vmap(jacrev(f))(angles)
    eps = 1e-6
    fd = torch.stack([(f(angles + eps * e) - f(angles - eps * e)) / (2 * eps) for e in torch.eye(3, dtype=torch.float64)], -1)
    torch.testing.assert_close(J, fd, atol=1e-8, rtol=0)
    torch.testing.assert_close(vmap(jacfwd(f))(angles), J)


def test_bad_orders_and_axes_are_refused():
    with pytest.raises(ValueError, match="Euler order"):
        rot.euler_to_matrix(torch.zeros(3), "XXY")
    with pytest.raises(ValueError, match="axis"):
        rot.axis_angle_to_matrix(3, torch.zeros(()))
