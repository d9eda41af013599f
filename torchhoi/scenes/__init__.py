"""Built-in scenes (each from the public API only)."""
from typing import Callable, NamedTuple

from .baseball import baseball, pitch_to_the_bat
from .juggling import make_it_juggle, three_ball_juggling
from .kick import kick_higher, soccer_kick
from .paddles import keep_juggling, three_paddles
from .passing import make_them_pass, two_jugglers
from .soccer import keep_it_up, soccer_juggling


class BuiltinScene(NamedTuple):
    """A scene builder, its horizon (s), a one-line description and its scripted edit session."""

    build: Callable
    horizon: float
    about: str
    script: Callable


#: Built-in scenes by name.
SCENES = {
    "baseball": BuiltinScene(baseball, 4.6, "a CMU pitcher (124_01) and batter (124_07): the pitch blend "
                             "weight, release and arm are edited to meet the bat, again after the batter moves",
                             pitch_to_the_bat),
    "soccer": BuiltinScene(soccer_juggling, 2.8, "soccer-ball juggling with foot, knee and head, authored from a "
                           "crude key-posed keepie-uppie (real CMU skeleton)", keep_it_up),
    "kick": BuiltinScene(soccer_kick, 1.9, "a real CMU soccer kick (10_03) volleying a tossed ball", kick_higher),
    "juggling": BuiltinScene(three_ball_juggling, 3.3, "a three-ball cascade (6 throws and catches) authored from a "
                             "crude pretend-juggling motion (real CMU skeleton), a missed throw saved by blending "
                             "toward a forward-leaning catch, flying balls kept 0.2 m apart", make_it_juggle),
    "passing": BuiltinScene(two_jugglers, 2.4, "two crude jugglers passing six balls", make_them_pass),
    "paddles": BuiltinScene(lambda: three_paddles(2.0), 2.0, "three moving paddles keeping three balls in the air",
                            keep_juggling),
}

__all__ = ["SCENES", "BuiltinScene", "baseball", "keep_juggling", "pitch_to_the_bat", "kick_higher", "make_it_juggle", "soccer_kick",
           "three_ball_juggling", "three_paddles", "keep_it_up", "soccer_juggling", "make_them_pass", "two_jugglers"]
