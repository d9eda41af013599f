"""Balls, planes and body-part colliders: the parameters they own and their analytic gaps.

Symbols: ball centre ``x``, radius ``r``, velocity ``v``, spin ``w`` (world frame), orientation
``q`` (w, x, y, z); plane ``n . p = d`` with unit normal ``n`` (stored unnormalised: the normal
may be a control parameter, the paper's contact normals); colliders on body parts: a sphere
(centre point ``c``, radius ``r_c``), a capsule (segment ``a b``, radius ``r_c``) or an oriented
box (centre and face-centre points), their points being :class:`~torchhoi.motion.BodyPart` frames, so props (a bat) and body parts are alike.

Their gaps, contact normals and impulses are :mod:`torchhoi.sim.contact`'s; a collider says
which core it has (:meth:`SphereCollider.core_point`, :meth:`CapsuleCollider.core_point`).
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor, nn

from ..motion import BodyPart
from .contact.arrays import norm
from .contact.collider import box_point, segment_point
from .contact.plane import unit_normal

__all__ = ["Ball", "Plane", "SphereCollider", "CapsuleCollider", "BoxCollider"]

D = torch.float64


def _parameter(value, shape: tuple[int, ...], what: str) -> nn.Parameter:
    t = torch.as_tensor(value, dtype=D).clone()
    if t.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        raise ValueError(f"{what} must be finite, got {t.tolist()}")
    return nn.Parameter(t)


def _restitution(value, what: str) -> nn.Parameter:
    """A coefficient of restitution: a parameter in ``[0, 1]`` (above 1 a bounce gains energy)."""
    e = _parameter(value, (), what)
    value = float(e.detach())
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{what} must be in [0, 1], got {value!r}")
    return e


class Ball(nn.Module):
    """A rigid ball; its initial state and restitution are parameters (part of the control u).

    Args:
        position, velocity: ``(3,)`` at the scene's start time.
        spin: ``(3,)`` angular velocity (rad/s, world frame).
        radius (m), mass (kg): fixed.
        restitution: coefficient of restitution against anything (a pair's is the product of
            the ball's and the surface's).
        orientation: ``(4,)`` unit quaternion (w, x, y, z) at the start (a buffer).
        drag: aerodynamic drag per unit mass, ``k_d`` (1/m): ``dv/dt = -k_d |v| v`` (0: none).
        lift: Magnus coefficient ``k_m``: ``dv/dt = k_m (spin x v)`` (0: none). With either
            non-zero the ball flies by the ODE of :mod:`torchhoi.sim.flight`.
        friction: Coulomb coefficient at impacts with planes and parts (0: frictionless, spin
            never changes); see :mod:`torchhoi.sim.contact.surface`.

    >>> ball = Ball([0.0, 1.0, 0.0], [0.3, 2.0, 0.0], radius=0.11, restitution=0.7)
    >>> ball.position.tolist(), ball.radius
    ([0.0, 1.0, 0.0], 0.11)
    """

    def __init__(self, position: Tensor | Sequence[float], velocity: Tensor | Sequence[float], *, radius: float = 0.035,
                 mass: float = 0.13, restitution: float = 0.8, spin: Tensor | Sequence[float] = (0.0, 0.0, 0.0),
                 orientation: Tensor | Sequence[float] = (1.0, 0.0, 0.0, 0.0), drag: float = 0.0,
                 lift: float = 0.0, friction: float = 0.0) -> None:
        super().__init__()
        if not radius > 0 or not mass > 0:
            raise ValueError(f"radius and mass must be positive, got {radius!r}, {mass!r}")
        if not drag >= 0 or not friction >= 0:
            raise ValueError(f"drag and friction must be >= 0, got {drag!r}, {friction!r}")
        self.friction = float(friction)
        self.radius = float(radius)
        self.mass = float(mass)
        self.drag = float(drag)
        self.lift = float(lift)
        self.position = _parameter(position, (3,), "ball position")
        self.velocity = _parameter(velocity, (3,), "ball velocity")
        self.spin = _parameter(spin, (3,), "ball spin")
        self.restitution = _restitution(restitution, "ball restitution")
        q = torch.as_tensor(orientation, dtype=D)
        self.register_buffer("orientation", q / q.norm())

    @property
    def has_air_forces(self) -> bool:
        """Whether the ball feels drag or lift (then its flights are integrated as ODEs)."""
        return self.drag != 0.0 or self.lift != 0.0

    @property
    def inertia(self) -> float:
        """Moment of inertia of a solid sphere, ``2/5 m r^2``."""
        return 0.4 * self.mass * self.radius ** 2


class Plane(nn.Module):
    """A static plane ``n . p = offset`` (``n`` normalised on use); balls stay on the ``+n`` side.

    >>> Plane([0.0, 1.0, 1.0], 0.5).unit_normal().tolist()   # n . x = offset, n scaled to 1 here
    [0.0, 0.7071067811865475, 0.7071067811865475]
    """

    def __init__(self, normal: Tensor | Sequence[float] = (0.0, 1.0, 0.0), offset: float = 0.0, *,
                 restitution: float = 1.0) -> None:
        super().__init__()
        self.normal = _parameter(normal, (3,), "plane normal")
        if float(self.normal.detach().norm()) < 1e-12:
            raise ValueError("plane normal must not be zero")
        self.offset = _parameter(offset, (), "plane offset")
        self.restitution = _restitution(restitution, "plane restitution")

    def unit_normal(self) -> Tensor:
        """The plane's normal scaled to length 1 ``(3,)`` (differentiable in :attr:`normal`)."""
        return unit_normal(self.normal)


class SphereCollider(nn.Module):
    """A sphere of radius ``radius`` centred on a body part (or prop) point ``centre``.

    >>> import torchhoi
    >>> skeleton, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT)
    >>> motion = torchhoi.SplineMotion.fit(skeleton, clip.trimmed(1, 121))
    >>> head = SphereCollider(torchhoi.BodyPart.on(motion, "Head"), 0.1, restitution=0.9)
    >>> len(head.points), head.radius
    (1, 0.1)
    """

    #: the core is one point whatever the ball's position (fast paths skip the nearest-point search)
    point_core = True
    #: how far the core reaches beyond its points' bounding box (broad phases pad by it)
    core_pad = 0.0

    def __init__(self, centre: BodyPart, radius: float, *, restitution: float = 1.0) -> None:
        super().__init__()
        if not radius > 0:
            raise ValueError(f"collider radius must be positive, got {radius!r}")
        self.points: list[BodyPart] = [centre]
        self.radius = float(radius)
        self.restitution = _restitution(restitution, "collider restitution")

    def core_point(self, x: Tensor, positions: Sequence[Tensor], velocities: Sequence[Tensor]) -> tuple[Tensor, Tensor]:
        """The centre and its velocity (nearest to any ``x``); see :mod:`~torchhoi.sim.contact.collider`."""
        return positions[0], velocities[0]

    def rate_spread(self, velocities: Sequence[Tensor]) -> Tensor | float:
        """How much faster than the nearest core point any other one moves: 0 (a point)."""
        return 0.0

    def wireframe(self, positions: Sequence[Tensor]) -> tuple[list[Tensor], list[tuple[int, int]]]:
        """What a viewer draws: vertices (spheres of :attr:`radius` there) and edges between them."""
        return [positions[0]], []


class CapsuleCollider(nn.Module):
    """A capsule: points within ``radius`` of the segment between body-part points ``a`` and ``b``
    (a forearm, a shin, a bat)."""

    point_core = False
    core_pad = 0.0  # the segment lies inside its ends' bounding box

    def __init__(self, a: BodyPart, b: BodyPart, radius: float, *, restitution: float = 1.0) -> None:
        super().__init__()
        if not radius > 0:
            raise ValueError(f"collider radius must be positive, got {radius!r}")
        if a.motion is not b.motion:
            raise ValueError("both capsule end points must ride on the same motion")
        self.points = [a, b]
        self.radius = float(radius)
        self.restitution = _restitution(restitution, "collider restitution")

    def core_point(self, x: Tensor, positions: Sequence[Tensor], velocities: Sequence[Tensor]) -> tuple[Tensor, Tensor]:
        """The segment's point nearest ``x`` and its velocity; see :mod:`~torchhoi.sim.contact.collider`."""
        return segment_point(x, positions[0], positions[1], velocities[0], velocities[1])

    def rate_spread(self, velocities: Sequence[Tensor]) -> Tensor | float:
        """``|v_b - v_a|``: how fast the segment's far points can move relative to the nearest one."""
        return norm(velocities[1] - velocities[0])

    def wireframe(self, positions: Sequence[Tensor]) -> tuple[list[Tensor], list[tuple[int, int]]]:
        """Both ends and the shaft between them."""
        return list(positions), [(0, 1)]


class BoxCollider(nn.Module):
    """An oriented box (a paddle, a table top, a bat's barrel) fixed to a body-part or prop frame
    ``centre``: its centre there, its edges along the frame's axes, half extents ``(3,)`` (m),
    its surface rounded by ``radius`` (0: sharp edges). Its points are the centre and the three
    face centres ``centre + h_i e_i`` (rigidly attached, so one motion moves them all)."""

    point_core = False

    def __init__(self, centre: BodyPart, half_extents: Tensor | Sequence[float], *, radius: float = 0.0,
                 restitution: float = 1.0) -> None:
        super().__init__()
        h = torch.as_tensor(half_extents, dtype=D)
        if h.shape != (3,) or not bool((h > 0).all()):
            raise ValueError(f"half_extents must be three positive lengths, got {h.tolist()}")
        if not radius >= 0:
            raise ValueError(f"box radius must be >= 0, got {radius!r}")
        self.half_extents = tuple(h.tolist())
        self.points = [centre] + [centre.attach(torch.eye(3, dtype=D)[i] * h[i], name=f"{centre.name}+face{i}")
                                  for i in range(3)]
        self.radius = float(radius)
        self.restitution = _restitution(restitution, "collider restitution")
        self.core_pad = float(h.sum())  # the corners lie this far from the points' bounding box at most

    def core_point(self, x: Tensor, positions: Sequence[Tensor], velocities: Sequence[Tensor]) -> tuple[Tensor, Tensor]:
        """The box's point nearest ``x`` and its velocity; see :mod:`~torchhoi.sim.contact.collider`."""
        return box_point(x, positions[0], positions[1:], velocities[0], velocities[1:])

    def rate_spread(self, velocities: Sequence[Tensor]) -> Tensor | float:
        """``sum_i |v_i - v_c|``: how fast any box point can move relative to the nearest one."""
        return sum(norm(v - velocities[0]) for v in velocities[1:])

    def wireframe(self, positions: Sequence[Tensor]) -> tuple[list[Tensor], list[tuple[int, int]]]:
        """The eight corners and the twelve edges."""
        c = positions[0]
        u = [p - c for p in positions[1:]]
        signs = [(i, j, k) for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)]
        corners = [c + i * u[0] + j * u[1] + k * u[2] for i, j, k in signs]
        edges = [(a, b) for a in range(8) for b in range(a + 1, 8)
                 if sum(x != y for x, y in zip(signs[a], signs[b])) == 1]
        return corners, edges


def collider_points(colliders: Sequence[nn.Module]) -> list[BodyPart]:
    """Every body-part point of ``colliders``, in order (sphere: 1, capsule: 2)."""
    return [p for c in colliders for p in c.points]
