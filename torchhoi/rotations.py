"""Rotations as differentiable, batched torch functions.

Representations and symbols:

* ``q``: unit quaternion, shape ``(..., 4)``, **(w, x, y, z)** (scalar first, as PyTorch3D and
  MuJoCo). ``q`` and ``-q`` are the same rotation.
* ``R``: rotation matrix, shape ``(..., 3, 3)``; it maps body coordinates to world coordinates,
  ``x_world = R @ x_body``.
* ``v``: rotation vector (axis times angle in radians), shape ``(..., 3)``.
* Euler angles, shape ``(..., 3)`` in radians, with an ``order`` string such as ``"ZYX"``: the
  rotations are **intrinsic** and composed left to right, ``R = R_Z(a0) @ R_Y(a1) @ R_X(a2)``,
  which is how a BVH ``CHANNELS ... Zrotation Yrotation Xrotation`` line is read. The same as
  SciPy's ``Rotation.from_euler("ZYX", ...)`` (upper case = intrinsic).
* ``w``: angular velocity, shape ``(..., 3)``, in the world frame unless ``frame="body"``.

Every function takes any number of leading batch dimensions, is free of ``.item()``, in-place
writes and Python branches on tensor values, and therefore works under ``torch.func.jacrev``,
``jacfwd`` and ``vmap``. Functions with a removable singularity at zero angle (rotation vectors,
quaternion logarithm) switch to a Taylor series there through a "safe" ``torch.where`` so that
their gradients stay finite at exactly zero.
"""
from __future__ import annotations

import math  # noqa: F401  (the doctests use it)


import torch
from torch import Tensor

__all__ = [
    "EULER_ORDERS",
    "skew",
    "unskew",
    "quat_identity",
    "quat_normalize",
    "quat_mul",
    "quat_conjugate",
    "quat_rotate",
    "quat_to_matrix",
    "matrix_to_quat",
    "rotvec_to_quat",
    "quat_to_rotvec",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "axis_angle_to_matrix",
    "euler_to_matrix",
    "matrix_to_euler",
    "euler_to_quat",
    "quat_to_euler",
    "quat_integrate",
    "angular_velocity_from_matrices",
]

#: The six Tait-Bryan axis orders (each axis once), as BVH files use them.
EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")

_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}
# Below this squared angle the rotation-vector maps use their Taylor series. With the terms kept
# below the truncation error is < 1e-17 at the switch, i.e. at the float64 rounding level.
_SMALL_ANGLE_SQ = 1e-6


def _safe_where_small(x_sq: Tensor, threshold: float) -> tuple[Tensor, Tensor]:
    """``(small, x_sq_safe)``: the mask ``x_sq < threshold`` and ``x_sq`` with the small entries
    replaced by 1, so the large-angle branch is never evaluated (nor differentiated) at 0."""
    small = x_sq < threshold
    return small, torch.where(small, torch.ones_like(x_sq), x_sq)


def skew(v: Tensor) -> Tensor:
    """The cross-product matrix ``[v]_x`` with ``skew(a) @ b == cross(a, b)``.

    Args:
        v: ``(..., 3)``.
    Returns:
        ``(..., 3, 3)``.

    >>> skew(torch.tensor([1.0, 2.0, 3.0])) @ torch.tensor([0.0, 0.0, 1.0])
    tensor([ 2., -1.,  0.])
    """
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).unflatten(-1, (3, 3))


def unskew(m: Tensor) -> Tensor:
    """The vector of the antisymmetric part of ``m`` (the inverse of :func:`skew`).

    Args:
        m: ``(..., 3, 3)``.
    Returns:
        ``(..., 3)``.
    """
    return 0.5 * torch.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], dim=-1
    )


def quat_identity(*batch: int, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None) -> Tensor:
    """Identity quaternions ``(*batch, 4)``, (w, x, y, z) = (1, 0, 0, 0)."""
    q = torch.zeros(*batch, 4, dtype=dtype, device=device)
    return q + torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=dtype, device=device)


def quat_normalize(q: Tensor) -> Tensor:
    """``q / |q|`` for quaternions ``(..., 4)`` (w, x, y, z)."""
    return q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)


def _table(rows: list[list[float]], like: Tensor) -> Tensor:
    """A constant matrix in ``like``'s dtype and on its device (made once per dtype and device)."""
    key = (id(rows), like.dtype, like.device)
    hit = _TABLES.get(key)
    if hit is None:
        with torch.inference_mode(False):  # an ordinary tensor, whichever mode asks first (autograd saves it)
            hit = _TABLES[key] = torch.tensor(rows, dtype=like.dtype, device=like.device)
    return hit


_TABLES: dict = {}

# The Hamilton product as one bilinear map: (a * b)_i = sum_jk H[i, 4 j + k] a_j b_k (one outer
# product and one matrix product instead of ~30 scalar ops: what a replay's orientation updates cost).
_HAMILTON = [[0.0] * 16 for _ in range(4)]
for _i, _terms in enumerate([[(1, 0, 0), (-1, 1, 1), (-1, 2, 2), (-1, 3, 3)],
                             [(1, 0, 1), (1, 1, 0), (1, 2, 3), (-1, 3, 2)],
                             [(1, 0, 2), (-1, 1, 3), (1, 2, 0), (1, 3, 1)],
                             [(1, 0, 3), (1, 1, 2), (-1, 2, 1), (1, 3, 0)]]):
    for _sign, _j, _k in _terms:
        _HAMILTON[_i][4 * _j + _k] = float(_sign)


# Shepperd's candidates for matrix_to_quat: candidate c, component k = sum_ij S[4 c + k, 3 i + j] m_ij
# (+ 1 on the diagonal). Candidate k is 4 q_k q: the diagonal entries are 4 q_k^2 (1 +- m00 +- m11
# +- m22), the others the sums and differences of the off-diagonal pairs.
_SHEPPERD = [[0.0] * 9 for _ in range(16)]
_SHEPPERD_ONES = [1.0 if r % 5 == 0 else 0.0 for r in range(16)]
for _c, _signs in enumerate([(1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)]):
    for _d, _sign in enumerate(_signs):
        _SHEPPERD[5 * _c][4 * _d] = float(_sign)
for (_a, _b), _pair in {(0, 1): ((2, 1), (1, 2), -1), (0, 2): ((0, 2), (2, 0), -1), (0, 3): ((1, 0), (0, 1), -1),
                        (1, 2): ((1, 0), (0, 1), 1), (1, 3): ((0, 2), (2, 0), 1), (2, 3): ((2, 1), (1, 2), 1)}.items():
    (_i, _j), (_k, _l), _sign = _pair
    for _row in (4 * _a + _b, 4 * _b + _a):  # symmetric: candidate a's component b is candidate b's component a
        _SHEPPERD[_row][3 * _i + _j] = 1.0
        _SHEPPERD[_row][3 * _k + _l] = float(_sign)


def quat_mul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product ``a * b`` of quaternions ``(..., 4)`` (w, x, y, z); broadcasts.

    As rotations, ``quat_to_matrix(quat_mul(a, b)) == quat_to_matrix(a) @ quat_to_matrix(b)``.
    """
    a, b = torch.broadcast_tensors(a, b)
    outer = (a[..., :, None] * b[..., None, :]).flatten(-2)  # (..., 16): a_j b_k
    return outer @ _table(_HAMILTON, outer).T


def quat_conjugate(q: Tensor) -> Tensor:
    """Conjugate ``(w, -x, -y, -z)`` of quaternions ``(..., 4)``; the inverse of a unit one."""
    return q * torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=q.dtype, device=q.device)


def quat_rotate(q: Tensor, p: Tensor) -> Tensor:
    """Rotate points ``p`` ``(..., 3)`` by unit quaternions ``q`` ``(..., 4)`` (w, x, y, z).

    Uses ``p' = p + 2 w (u x p) + 2 u x (u x p)`` with ``u = (x, y, z)``; broadcasts.
    """
    u, p = torch.broadcast_tensors(q[..., 1:], p)
    w = q[..., :1]
    uxp = torch.linalg.cross(u, p, dim=-1)
    return p + 2.0 * w * uxp + 2.0 * torch.linalg.cross(u, uxp, dim=-1)


def quat_to_matrix(q: Tensor) -> Tensor:
    """Rotation matrices ``(..., 3, 3)`` of quaternions ``(..., 4)`` (w, x, y, z).

    ``q`` need not be unit: it is normalised first.
    """
    w, x, y, z = quat_normalize(q).unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).unflatten(-1, (3, 3))


def matrix_to_quat(R: Tensor) -> Tensor:
    """Unit quaternions ``(..., 4)`` (w, x, y, z), with ``w >= 0``, of rotation matrices ``(..., 3, 3)``.

    Computes all four of Shepperd's candidates (each divides by the largest of ``|w|, |x|, |y|,
    |z|`` it assumes) and gathers the best-conditioned one per matrix, so there is no branch on
    tensor values and the result is accurate near 180 degrees as well.
    """
    # every candidate's entries are linear in R's: one matrix product (and a constant) for all 16
    flat = R.flatten(-2) @ _table(_SHEPPERD, R).T + _table(_SHEPPERD_ONES, R)
    candidates = flat.unflatten(-1, (4, 4))  # (..., 4 candidates, 4)
    four_sq = torch.diagonal(candidates, dim1=-2, dim2=-1)
    best = four_sq.detach().argmax(dim=-1)
    index = best[..., None, None].expand(*best.shape, 1, 4)
    chosen = torch.gather(candidates, -2, index).squeeze(-2)
    # 4 q_k q has norm 4 |q_k| = 2 sqrt(four_sq_k): normalising removes it and keeps gradients simple.
    q = quat_normalize(chosen)
    return torch.where(q[..., :1] < 0, -q, q)


def rotvec_to_quat(v: Tensor) -> Tensor:
    """Unit quaternions ``(..., 4)`` (w, x, y, z) of rotation vectors ``(..., 3)`` (radians).

    ``q = (cos(theta/2), sin(theta/2) v / theta)``; exact gradient at ``theta = 0``.
    """
    theta_sq = (v * v).sum(-1, keepdim=True)
    small, theta_sq_safe = _safe_where_small(theta_sq, _SMALL_ANGLE_SQ)
    theta = torch.sqrt(theta_sq_safe)
    half = 0.5 * theta
    w = torch.where(small, 1.0 - theta_sq / 8.0 + theta_sq * theta_sq / 384.0, torch.cos(half))
    k = torch.where(small, 0.5 - theta_sq / 48.0 + theta_sq * theta_sq / 3840.0, torch.sin(half) / theta)
    return torch.cat([w, k * v], dim=-1)


def quat_to_rotvec(q: Tensor) -> Tensor:
    """Rotation vectors ``(..., 3)`` with angle in ``[0, pi]`` of quaternions ``(..., 4)`` (w, x, y, z).

    ``q`` is normalised and put on the ``w >= 0`` hemisphere first. Exact gradient at identity.
    """
    q = quat_normalize(q)
    q = torch.where(q[..., :1] < 0, -q, q)
    w = q[..., :1]
    u = q[..., 1:]
    n_sq = (u * u).sum(-1, keepdim=True)
    small, n_sq_safe = _safe_where_small(n_sq, _SMALL_ANGLE_SQ)
    n = torch.sqrt(n_sq_safe)
    # theta / n with theta = 2 atan2(n, w); near n = 0 (so w ~ 1): 2/w (1 - n^2 / (3 w^2) + n^4 / (5 w^4)).
    r = n_sq / (w * w)
    k = torch.where(small, 2.0 / w * (1.0 - r / 3.0 + r * r / 5.0), 2.0 * torch.atan2(n, w) / n)
    return k * u


def rotvec_to_matrix(v: Tensor) -> Tensor:
    """Rotation matrices ``(..., 3, 3)`` of rotation vectors ``(..., 3)`` (Rodrigues' formula).

    ``R = I + (sin t / t) K + ((1 - cos t) / t^2) K^2`` with ``K = skew(v)``; exact gradient at 0.
    """
    theta_sq = (v * v).sum(-1)[..., None, None]
    small, theta_sq_safe = _safe_where_small(theta_sq, _SMALL_ANGLE_SQ)
    theta = torch.sqrt(theta_sq_safe)
    a = torch.where(small, 1.0 - theta_sq / 6.0 + theta_sq * theta_sq / 120.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta_sq / 24.0 + theta_sq * theta_sq / 720.0,
                    (1.0 - torch.cos(theta)) / theta_sq_safe)
    K = skew(v)
    eye = torch.eye(3, dtype=v.dtype, device=v.device)
    return eye + a * K + b * (K @ K)


def matrix_to_rotvec(R: Tensor) -> Tensor:
    """Rotation vectors ``(..., 3)`` (angle in ``[0, pi]``) of rotation matrices ``(..., 3, 3)``."""
    return quat_to_rotvec(matrix_to_quat(R))


def axis_angle_to_matrix(axis: int, angle: Tensor) -> Tensor:
    """Rotation matrices ``(..., 3, 3)`` about coordinate axis ``axis`` (0=X, 1=Y, 2=Z) by ``angle``
    ``(...)`` radians (right-handed)."""
    c, s = torch.cos(angle), torch.sin(angle)
    o, i = torch.zeros_like(angle), torch.ones_like(angle)
    if axis == 0:
        rows = [i, o, o, o, c, -s, o, s, c]
    elif axis == 1:
        rows = [c, o, s, o, i, o, -s, o, c]
    elif axis == 2:
        rows = [c, -s, o, s, c, o, o, o, i]
    else:
        raise ValueError(f"axis must be 0, 1 or 2, got {axis!r}")
    return torch.stack(rows, dim=-1).unflatten(-1, (3, 3))


def _check_order(order: str) -> tuple[int, int, int]:
    if not isinstance(order, str) or order.upper() not in EULER_ORDERS:
        raise ValueError(f"Euler order must be one of {EULER_ORDERS}, got {order!r}")
    i, j, k = (_AXIS_INDEX[c] for c in order.upper())
    return i, j, k


def euler_to_matrix(angles: Tensor, order: str) -> Tensor:
    """Rotation matrices ``(..., 3, 3)`` of intrinsic Euler angles ``(..., 3)`` (radians).

    ``order="ZYX"`` gives ``R_Z(angles[..., 0]) @ R_Y(angles[..., 1]) @ R_X(angles[..., 2])``
    (SciPy ``Rotation.from_euler("ZYX", angles)``; a BVH ``Zrotation Yrotation Xrotation`` joint).

    >>> R = euler_to_matrix(torch.tensor([math.pi / 2, 0.0, 0.0]), "ZYX")
    >>> torch.allclose(R @ torch.tensor([1.0, 0.0, 0.0]), torch.tensor([0.0, 1.0, 0.0]), atol=1e-7)
    True
    """
    i, j, k = _check_order(order)
    a0, a1, a2 = angles.unbind(-1)
    return axis_angle_to_matrix(i, a0) @ axis_angle_to_matrix(j, a1) @ axis_angle_to_matrix(k, a2)


def matrix_to_euler(R: Tensor, order: str) -> Tensor:
    """Intrinsic Euler angles ``(..., 3)`` (radians) of rotation matrices ``(..., 3, 3)``.

    The inverse of :func:`euler_to_matrix`: the middle angle lies in ``[-pi/2, pi/2]``, the others
    in ``(-pi, pi]``. At gimbal lock (middle angle +-pi/2) the first and last angles are not
    unique; the last one is then set to 0 and the first carries the whole rotation.
    """
    i, j, k = _check_order(order)
    # Sign of the permutation (i, j, k): +1 for the cyclic orders XYZ, YZX, ZXY.
    s = 1.0 if (j - i) % 3 == 1 else -1.0
    sin_b = (s * R[..., i, k]).clamp(-1.0, 1.0)
    b = torch.asin(sin_b)
    # cos(b)^2 from the two entries that hold it for the last angle; exact unlike 1 - sin^2.
    cos_b_sq = R[..., i, i] ** 2 + R[..., i, j] ** 2
    locked = cos_b_sq < 1e-20
    a_regular = torch.atan2(-s * R[..., j, k], R[..., k, k])
    c_regular = torch.atan2(-s * R[..., i, j], R[..., i, i])
    # Gimbal lock: with c = 0, R[j, :] and R[k, :] depend on a only:
    # R[k, j] = s sin(a) (up to the sign of sin b), R[j, j] = cos(a).
    a_locked = torch.atan2(s * R[..., k, j], R[..., j, j])
    a = torch.where(locked, a_locked, a_regular)
    c = torch.where(locked, torch.zeros_like(c_regular), c_regular)
    return torch.stack([a, b, c], dim=-1)


def euler_to_quat(angles: Tensor, order: str) -> Tensor:
    """Unit quaternions ``(..., 4)`` (w, x, y, z) of intrinsic Euler angles ``(..., 3)`` (radians)."""
    i, j, k = _check_order(order)
    q = []
    for axis, a in zip((i, j, k), angles.unbind(-1)):
        half = 0.5 * a
        zero = torch.zeros_like(a)
        parts = [torch.cos(half), zero, zero, zero]
        parts[1 + axis] = torch.sin(half)
        q.append(torch.stack(parts, dim=-1))
    return quat_mul(quat_mul(q[0], q[1]), q[2])


def quat_to_euler(q: Tensor, order: str) -> Tensor:
    """Intrinsic Euler angles ``(..., 3)`` (radians) of quaternions ``(..., 4)`` (w, x, y, z)."""
    return matrix_to_euler(quat_to_matrix(q), order)


def quat_integrate(q: Tensor, w: Tensor, dt: Tensor | float, frame: str = "world") -> Tensor:
    """Orientation after turning at constant angular velocity ``w`` for time ``dt``; exact.

    Args:
        q: ``(..., 4)`` unit quaternions (w, x, y, z) at the start.
        w: ``(..., 3)`` angular velocity (rad/s), in the world frame (``frame="world"``, then
            ``q(dt) = exp(w dt / 2) * q``) or the body frame (``frame="body"``, then
            ``q(dt) = q * exp(w dt / 2)``).
        dt: time step, a float or a tensor broadcastable to ``(..., 1)``.
    Returns:
        ``(..., 4)`` unit quaternions.
    """
    if not torch.is_tensor(dt):
        dt = torch.as_tensor(dt, dtype=w.dtype, device=w.device)
    if dt.dim() > 0:
        dt = dt[..., None]
    dq = rotvec_to_quat(w * dt)
    if frame == "world":
        return quat_mul(dq, q)
    if frame == "body":
        return quat_mul(q, dq)
    raise ValueError(f"frame must be 'world' or 'body', got {frame!r}")


def angular_velocity_from_matrices(R: Tensor, R_dot: Tensor, frame: str = "world") -> Tensor:
    """Angular velocity ``(..., 3)`` from a rotation ``R`` and its time derivative ``R_dot`` ``(..., 3, 3)``.

    World frame: ``skew(w) = R_dot @ R^T``; body frame: ``skew(w_body) = R^T @ R_dot``. The
    antisymmetric part is taken, so a slightly non-orthogonal ``R_dot`` (finite differences)
    gives the nearest angular velocity.
    """
    if frame == "world":
        return unskew(R_dot @ R.transpose(-1, -2))
    if frame == "body":
        return unskew(R.transpose(-1, -2) @ R_dot)
    raise ValueError(f"frame must be 'world' or 'body', got {frame!r}")
