"""Small scenes shared by the simulation tests."""
import math

import torch

import torchhoi
from torchhoi.motion import BodyPart, SplineMotion
from torchhoi.sim import Ball, CapsuleCollider, Plane, Scene, SphereCollider

D = torch.float64


def rig(dofs_of_t, duration=3.0, fps=120):
    """A two-joint rig (translating base, hinged arm) following ``dofs_of_t(t) -> (F, 4)``."""
    skel = torchhoi.Skeleton(["base", "arm"], [-1, 0], torch.tensor([[0.0, 0, 0], [0.0, 0, 0]]),
                             [("Xposition", "Yposition", "Zposition"), ("Zrotation",)])
    t = torch.arange(0, int(duration * fps) + 1, dtype=D) / fps
    return SplineMotion.fit(skel, torchhoi.Clip(dofs_of_t(t), 1 / fps))


def paddle_scene(n_bounces_target: float = 2.9):
    """A ball juggled on a moving spherical paddle: several paddle contacts and a ground."""
    motion = rig(lambda t: torch.stack([0 * t, 0.9 + 0.05 * torch.sin(2 * math.pi * t / 0.55), 0 * t, 0 * t], -1))
    s = Scene()
    s.add_character("hand", motion)
    s.add_collider("paddle", SphereCollider(BodyPart.on(motion, "arm"), 0.3, restitution=0.9))
    s.add_ball("ball", Ball([0.01, 1.5, 0.0], [0.0, 0.0, 0.0], radius=0.05, restitution=0.97))
    s.add_plane("ground", Plane())
    return s


def bat_scene(speed: float = 2.0, radius: float = 0.03):
    """A ball thrown at a swinging capsule 'bat' on the rig's arm."""
    motion = rig(lambda t: torch.stack([0 * t, 1.0 + 0 * t, 0 * t, 1.5 * torch.sin(speed * t) - 0.5], -1))
    s = Scene()
    s.add_character("batter", motion)
    a = BodyPart.on(motion, "arm", [0.1, 0.0, 0.0])
    s.add_collider("bat", CapsuleCollider(a, a.attach([0.7, 0.0, 0.0]), radius, restitution=0.8))
    s.add_ball("ball", Ball([2.0, 1.6, 0.0], [-4.0, 1.0, 0.0], radius=0.04, restitution=0.9))
    s.add_plane("ground", Plane())
    return s


def catching_scene(hold=None):
    """A bobbing palm under a falling ball; with ``hold`` the palm catches it (a Grasp) and,
    released while decelerating faster than gravity, throws it up again."""
    from torchhoi.sim import Grasp
    motion = rig(lambda t: torch.stack([0 * t, 1.0 + 0.25 * torch.sin(8 * t), 0 * t, 0.5 * t], -1))
    s = Scene()
    s.add_character("hand", motion)
    s.add_collider("palm", SphereCollider(BodyPart.on(motion, "arm"), 0.04))
    s.add_ball("ball", Ball([0.02, 2.0, 0.0], [0.0, 0.0, 0.0], radius=0.035))
    if hold is not None:
        s.add_grasp("catch", Grasp("ball", "palm", hold=hold))
    return s


def capsule_scene():
    """The paddles (to 1.2 s) with a capsule on the middle paddle and two balls dropped on it,
    one in its interior and one past its end (the bat's collider, in small)."""
    from torchhoi.scenes import three_paddles
    scene = three_paddles(1.2)
    motion = scene.characters["paddler"]
    scene.add_collider("bar", CapsuleCollider(BodyPart.on(motion, "p1", [-0.4, 0.45, 0.0]),
                                              BodyPart.on(motion, "p1", [0.5, 0.6, 0.1]), 0.04, restitution=0.8))
    scene.add_ball("high", Ball([0.1, 1.6, 0.02], [0.1, 0.0, 0.0], radius=0.05, restitution=0.9))
    scene.add_ball("end", Ball([0.53, 1.8, 0.1], [0.0, 0.0, 0.0], radius=0.05, restitution=0.9))
    return scene


def bouncing_ball():
    """One ball thrown over the ground (restitution 0.8, the ground's 1): the editor-input and
    session tests' scene."""
    s = Scene()
    s.add_ball("b", Ball([0.0, 1.0, 0.0], [1.0, 2.0, 0.3], radius=0.1, restitution=0.8))
    s.add_plane("ground", Plane())
    return s


def ball_dropped_on_hand(model, joint: str = "RightHand"):
    """A scene whose only character is ``model``, a sphere on its ``joint`` and a ball dropped onto
    it from rest so that they meet at ~0.4 s."""
    scene = Scene()
    scene.add_character("prior", model)
    hand = BodyPart.on(model, joint)
    scene.add_collider("hand", SphereCollider(hand, 0.05))
    x = hand.state(torch.tensor(0.4, dtype=torch.float64)).position.detach()
    scene.add_ball("ball", Ball((x + torch.tensor([0.0, 0.1 + 0.5 * 9.81 * 0.4 ** 2, 0.0], dtype=torch.float64)).tolist(),
                                [0.0, 0.0, 0.0], radius=0.05))
    return scene


def juggler_points(blend_is_control: bool = False):
    """The juggling scene and three points on its juggler (two hands, one of them offset, and a
    turned point on the head); ``blend_is_control``: its blend weight, which has no separable
    block (its columns by forward mode), is a control too, away from its bound."""
    from torchhoi.scenes import three_ball_juggling
    scene = three_ball_juggling()
    if blend_is_control:
        scene.unfreeze("characters.juggler.blend")
        with torch.no_grad():
            scene.characters["juggler"].alpha_param.fill_(0.05)
    motion = scene.characters["juggler"]
    points = [BodyPart.on(motion, "RightHand", [0.01, 0.02, -0.03]), BodyPart.on(motion, "LeftHand"),
              BodyPart.on(motion, "Head", [0.0, 0.1, 0.0], rotation=[0.9238795, 0.3826834, 0.0, 0.0])]
    return scene, points
