"""Every interaction's physics, each written once: the one place detection, the replay and the
closed-form edit path take it from.

======================  ==========================================================================
module                  definitions
======================  ==========================================================================
:mod:`.arrays`          the few operations that differ between tensors and NumPy arrays
:mod:`.plane`           the gap to a plane and its first approaching root along a ballistic flight
:mod:`.collider`        a collider's core point nearest the ball (sphere: its centre; capsule: the
                        closest point of its segment), the gap, the normal, that point's velocity
:mod:`.surface`         the impulse against a plane or a moving collider (restitution, Coulomb friction)
:mod:`.ball_pair`       the gap between two balls and their impulse
:mod:`.grasp`           the catch (offset in the hand's frame) and the held state (riding on the hand)
:mod:`.rest`            resting contact: on which touched planes a ball rests, and its projection
======================  ==========================================================================

Each is plain arithmetic over its inputs (with :mod:`.arrays` where tensors, NumPy and dual
numbers differ), so the same code runs on torch tensors (differentiable, under ``torch.func``
transforms), on NumPy arrays (detection's sampled scans) and on NumPy dual numbers
(:mod:`.duals`: values with their derivatives, forward mode), and is tested against
``torch.func`` and closed forms (``tests/test_contact.py``). The closed-form edit path
(:mod:`torchhoi.sim.linear`) takes its event maps from them (:mod:`torchhoi.sim.linear.event_maps`)
and their local Jacobians from one evaluation on duals per event kind.
"""
from .ball_pair import ball_gap, ball_impulse, ball_normal
from .collider import box_point, capsule_closest, collider_contact, segment_point
from .grasp import catch_offset, held_position, held_state
from .plane import plane_gap, plane_root, plane_roots, unit_normal
from .rest import rest_projection, resting_planes
from .surface import SOLID_SPHERE, surface_impulse

__all__ = ["SOLID_SPHERE", "ball_gap", "ball_impulse", "ball_normal", "box_point", "capsule_closest", "catch_offset",
           "collider_contact", "held_position", "held_state", "plane_gap", "plane_root", "plane_roots", "rest_projection",
           "resting_planes", "segment_point",
           "surface_impulse", "unit_normal"]
