"""Built-in scenes (each from the public API only).

Every builder in :data:`SCENES` also takes ``motions={character: model}`` (or ``motion=model``
for a scene with one character): the scene is built as usual, then each named character gets
the user's model (:meth:`~torchhoi.sim.Scene.replace_motion`: colliders move to the same joints
on it). The builder's placements (ball starts, release times, where a batter stands) were
computed from its own motion, so a model fitted to the same clip keeps them meaningful.
"""
import functools
from typing import Callable, NamedTuple

from .baseball import baseball, pitch_to_the_bat
from .juggling import three_ball_juggling
from .juggling_session import make_it_juggle
from .kick import kick_higher, soccer_kick
from .paddles import keep_juggling, three_paddles
from .passing import make_them_pass, two_jugglers
from .soccer import keep_it_up, soccer_juggling
from .through_prior import through_prior


def with_motions(builder: Callable) -> Callable:
    """``builder`` taking also ``motions={character: model}`` or ``motion=model`` (see the module docstring)."""

    @functools.wraps(builder)
    def build(*args, motions: dict | None = None, motion=None, **options):
        scene = builder(*args, **options)
        chosen = dict(motions or {})
        if motion is not None:
            if len(scene.characters) != 1:
                raise ValueError(f"motion= needs a scene with one character; this one has {', '.join(scene.characters)}:"
                                 " pass motions={name: model}")
            chosen[next(iter(scene.characters))] = motion
        for name in chosen:
            if name not in scene.characters:
                raise KeyError(f"no character {name!r}; characters: {', '.join(scene.characters)}")
        for name, model in chosen.items():
            scene.replace_motion(name, model)
        return scene

    return build


class BuiltinScene(NamedTuple):
    """A scene builder, its horizon (s), a one-line description, its scripted edit session and
    the character its movies show close up in a corner (:meth:`~torchhoi.viz.Viewer.inset`: a
    wide scene, whose whole action leaves its people small; None: no inset)."""

    build: Callable
    horizon: float
    about: str
    script: Callable
    inset: str | None = None


#: Built-in scenes by name.
SCENES = {
    "baseball": BuiltinScene(with_motions(baseball), 4.6, "a CMU pitcher (124_01) and batter (124_07): the pitch blend "
                             "weight, release and arm are edited to meet the bat, again after the batter moves",
                             pitch_to_the_bat, inset="batter"),
    "soccer": BuiltinScene(with_motions(soccer_juggling), 2.8, "soccer-ball juggling with foot, knee and head, authored from a "
                           "crude key-posed keepie-uppie (real CMU skeleton)", keep_it_up),
    "kick": BuiltinScene(with_motions(soccer_kick), 1.9, "a real CMU soccer kick (10_03) volleying a tossed ball", kick_higher,
                         inset="kicker"),
    "juggling": BuiltinScene(with_motions(three_ball_juggling), 3.3, "a three-ball cascade (6 throws and catches) authored from a "
                             "crude pretend-juggling motion (real CMU skeleton), a missed throw saved by blending "
                             "toward a forward-leaning catch, flying balls kept 0.2 m apart", make_it_juggle),
    "passing": BuiltinScene(with_motions(two_jugglers), 2.4, "two crude jugglers passing six balls", make_them_pass),
    "paddles": BuiltinScene(with_motions(lambda **kw: three_paddles(2.0, **kw)), 2.0, "three moving paddles keeping three balls in the air",
                            keep_juggling),
}

__all__ = ["SCENES", "BuiltinScene", "with_motions", "baseball", "keep_juggling", "pitch_to_the_bat", "kick_higher", "make_it_juggle", "soccer_kick",
           "three_ball_juggling", "three_paddles", "keep_it_up", "soccer_juggling", "make_them_pass", "two_jugglers",
           "through_prior"]
