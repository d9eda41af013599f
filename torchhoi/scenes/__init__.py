"""Built-in scenes (each from the public API only)."""
from typing import Callable, NamedTuple

from .kick import kick_higher, soccer_kick
from .paddles import keep_juggling, three_paddles


class BuiltinScene(NamedTuple):
    """A scene builder, its horizon (s), a one-line description and its scripted edit session."""

    build: Callable
    horizon: float
    about: str
    script: Callable


#: Built-in scenes by name.
SCENES = {
    "kick": BuiltinScene(soccer_kick, 1.9, "a real CMU soccer kick (10_03) volleying a tossed ball", kick_higher),
    "paddles": BuiltinScene(lambda: three_paddles(2.0), 2.0, "three moving paddles keeping three balls in the air",
                            keep_juggling),
}

__all__ = ["SCENES", "BuiltinScene", "keep_juggling", "kick_higher", "soccer_kick", "three_paddles"]
