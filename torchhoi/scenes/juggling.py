"""Three-ball juggling authored from a crude "pretend juggling" motion (Jain & Liu, section 7).

Input: a real skeleton (CMU 02_02) standing, arms moving in small key-posed circles
(:func:`juggler_motion`; only the arm DOFs are editable), blended with weight 0 toward a
forward-leaning catch (:func:`lean_motion`, eq. 10); two balls in the right hand, one in the left,
released on a cascade beat (:func:`cascade_plan`: a throw every 0.4 s, alternating hands, each
ball caught 0.6 s after its throw and thrown again by the catching hand 0.6 s later). Thrown by
that crude motion the balls fly nowhere near the other hand.

The scripted session (:func:`~torchhoi.scenes.juggling_session.make_it_juggle`, in
:mod:`torchhoi.scenes.juggling_session`) does what the paper's animator does:

1. :func:`~torchhoi.scenes.juggling_session.author_cascade`: throw by throw, the ball is pinned just above the catching palm at its
   catch time (the horizon grows with the story), the arms change until it lands there, and the
   landing becomes a catch (a grasp held until the next throw from that hand), kept from then on
   (:func:`~torchhoi.scenes.juggling_session.keep_catch`);
2. the last throw is aimed ``bad_throw`` m in front of the hand: a miss, which
   :func:`~torchhoi.scenes.juggling_session.save_with_a_lean` saves by raising the blend weight toward the forward-leaning catch
   (cheap in the edit's metric) until the palm meets the ball;
3. :func:`~torchhoi.scenes.juggling_session.keep_apart`: flying balls that come closer than 0.2 m get a
   :class:`~torchhoi.edit.Clearance` inequality (the paper fixed ball-ball hits by dragging the
   hands); then the balls collide with each other and the floor again.
"""
from __future__ import annotations

import copy
import math
import torch

from .. import data
from ..bvh import CMU_UNIT, Clip, read_bvh
from ..motion import BlendMotion, BodyPart, SplineMotion, TimeWarp, key_pose_motion
from ..rotations import euler_to_matrix, matrix_to_euler
from ..sim import Ball, Grasp, Plane, Scene, SphereCollider

__all__ = ["three_ball_juggling", "juggler_motion", "author_catches", "cascade_plan", "lean_motion", "FLIGHT",
           "LEAN"]

#: (ball, throwing hand, release time, catching hand)
PLAN = (("b0", "rhand", 0.3, "lhand"), ("b1", "lhand", 0.7, "rhand"), ("b2", "rhand", 1.1, "lhand"))
#: seconds from a release to the catch the session asks for
FLIGHT = 0.6
_ARMS = ["RightArm", "RightForeArm", "RightHand", "LeftArm", "LeftForeArm", "LeftHand"]
_HANDS = {"rhand": "RightHand", "lhand": "LeftHand"}
BALL_RADIUS, HAND_RADIUS = 0.035, 0.04
_HOLD_TO_THE_END = 10.0  # s: a last catch is held past any horizon


def juggler_motion(*, facing_back_at: float | None = None, knot_spacing: int = 12, cycles: int = 5):
    """A standing CMU 02_02 skeleton whose arms (only they are editable) move in small key-posed
    circles: the crude "pretend juggling" input. With ``facing_back_at = d`` the juggler stands
    ``d`` metres in front of the default one, turned to face it (for passing)."""
    skeleton, clip = read_bvh(data.path("cmu_02_02_walk.bvh"), scale=CMU_UNIT, drop_first_frame=True)
    skeleton.lock()
    skeleton.unlock(_ARMS)  # pretend juggling: the arms move, the body stands
    base = clip.dofs[0].clone()
    if facing_back_at is not None:
        rot = [skeleton.dof_index("Hips", c) for c in ("Zrotation", "Yrotation", "Xrotation")]
        pos = [skeleton.dof_index("Hips", c) for c in ("Xposition", "Yposition", "Zposition")]
        R = euler_to_matrix(base[rot], "ZYX")
        forward = R[:, 2].clone()
        forward[1] = 0.0
        half_turn = torch.tensor([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]], dtype=torch.float64)
        base[rot] = matrix_to_euler(half_turn @ R, "ZYX")
        base[pos] = base[pos] + facing_back_at * forward / forward.norm()
    keys = []
    for k, t in enumerate((0.0, 0.2, 0.4)):
        c, s = math.cos(k * math.pi), math.sin(k * math.pi)
        keys.append((t, {"RightArm.Xrotation": -40 + 8 * c, "RightForeArm.Xrotation": -70 + 8 * s,
                         "LeftArm.Xrotation": -40 - 8 * c, "LeftForeArm.Xrotation": -70 - 8 * s}))
    return key_pose_motion(skeleton, keys, base=base, periodic=True, repeat=cycles, knot_spacing=knot_spacing)


def author_catches(editor, plan, flight: float, *, max_steps: int = 30) -> list:
    """The authoring session shared by the juggling scenes: nothing touches while each ball of
    ``plan`` ``[(ball, thrower, release, (character, catching joint, catching collider))]`` is
    asked to sit on its catching palm ``flight`` s after release; then hands and ground come back
    and every landing contact becomes a catch."""
    from ..edit import BallOnPart
    from .authoring import solve

    scene = editor.scene
    editor.max_drag = max(editor.max_drag, 0.3)  # authoring asks for moves of metres, not millimetres
    names = list(scene.balls) + list(scene.colliders) + list(scene.planes)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            scene.exclude_pair(a, b)
    for ball, _, release, (character, joint, _) in plan:
        editor.add(BallOnPart(f"land_{ball}", ball=ball, character=character, joint=joint, time=release + flight,
                              separation=[0.0, BALL_RADIUS + HAND_RADIUS, 0.0]))
    reports = solve(editor, "throw to the catching hand", max_steps=max_steps, reach=False)
    for ball, _, _, (_, _, catcher) in plan:
        scene.allow_pair(ball, catcher)
        scene.allow_pair(ball, "ground")
    traj = editor.trajectory()
    for ball, _, _, (_, _, catcher) in plan:
        if any((e.kind, e.ball, e.other) == ("collider", ball, catcher) for e in traj.events):
            editor.add_grasp_at(f"catch_{ball}", ball, catcher, hold=editor.t_end)
    return reports


def cascade_plan(throws: int = 6, *, first: float = 0.3, beat: float = 0.4, flight: float = FLIGHT) -> list:
    """A three-ball cascade: throw ``j`` at ``first + j * beat`` by the right hand for even ``j``,
    ball ``b{j % 3}``, caught by the other hand ``flight`` s later and thrown again from there
    three beats after its previous throw. Returns ``[(ball, thrower, release, catcher, catch)]``."""
    if flight >= 2 * beat:
        raise ValueError("each hand must throw before it catches: need flight < 2 * beat")
    plan = []
    for j in range(throws):
        thrower, catcher = ("rhand", "lhand") if j % 2 == 0 else ("lhand", "rhand")
        release = first + j * beat
        plan.append((f"b{j % 3}", thrower, release, catcher, release + flight))
    return plan


#: degrees of forward bend of the leaning catch
LEAN = {"LowerBack.Xrotation": 25.0, "Spine.Xrotation": 20.0, "Spine1.Xrotation": 10.0,
        "RightArm.Yrotation": 40.0, "RightArm.Zrotation": -40.0}  # the right hand reaches ~0.3 m forward


def lean_motion(motion, *, knot_spacing: int = 12) -> SplineMotion:
    """``motion`` bent forward at the waist, the right arm reaching forward (:data:`LEAN`), throughout, on a locked copy of its
    skeleton: blended in (eq. 10), the weight, not this clip's control points, is what an edit
    changes, and the difference it blends toward is the bend and the reach alone (the left arm
    keeps juggling)."""
    skeleton = copy.deepcopy(motion.skeleton)
    skeleton.lock()
    t = motion.times(120.0)
    dofs = motion(t).detach().clone()
    for name, degrees in LEAN.items():
        dofs[:, skeleton.dof_names.index(name)] += math.radians(degrees)
    lean = SplineMotion.fit(skeleton, Clip(dofs, 1.0 / 120.0), knot_spacing, unwrap=False)
    lean.start_time = motion.time_range[0]
    return lean


def three_ball_juggling(*, throws: int = 6, knot_spacing: int = 12, release_separation: float = 1e-3) -> Scene:
    """The crude input scene: :func:`juggler_motion` blended (weight 0 for now) toward a
    forward-leaning catch around the last catch, two balls in the right hand and one in the left,
    released on the cascade beat of :func:`cascade_plan`; hands, balls and the floor collide.
    ``release_separation`` (m, :attr:`Scene.release_separation`): the crude hand keeps rising
    after a throw; long cascades (10 or more throws) need 0.01 to keep its follow-through from
    hitting the ball it let go."""
    plan = cascade_plan(throws)
    juggle = juggler_motion(knot_spacing=knot_spacing, cycles=math.ceil((plan[-1][4] + 0.5) / 0.4))
    t_last = plan[-1][4]
    motion = BlendMotion([juggle, lean_motion(juggle)], [TimeWarp.identity(*juggle.time_range)],
                         window=(t_last - 0.05, t_last + 0.15), transition=0.25, alpha=0.0, alpha_scale=10.0)
    scene = Scene()
    scene.add_character("juggler", motion)
    for hand, joint in _HANDS.items():
        scene.add_collider(hand, SphereCollider(BodyPart.on(motion, joint), HAND_RADIUS))
    for k, (ball, hand, release, _, _) in enumerate(plan[:3]):
        scene.add_ball(ball, Ball([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], radius=BALL_RADIUS, restitution=0.5))
        scene.add_grasp(f"throw_{ball}", Grasp(ball, hand, release_time=release, offset=[0.0, 0.0, 0.045 * (k - 1)]))
    scene.add_plane("ground", Plane())
    scene.release_separation = release_separation
    for group in list(scene.groups()):
        if group != "characters.juggler.motion":
            scene.freeze(group)  # the balls ride in the hands; the beat is the juggler's
    scene.cascade = plan
    return scene


def __getattr__(name: str):
    """The scripted session's names (this module's before :mod:`torchhoi.scenes.juggling_session`
    was split out of it)."""
    from . import juggling_session

    if name in juggling_session.__all__:
        return getattr(juggling_session, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
