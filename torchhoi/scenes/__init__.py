"""Built-in scenes (each from the public API only)."""
from .kick import soccer_kick
from .paddles import three_paddles

#: Built-in scenes by name: (builder returning a Scene, horizon in seconds, one-line description).
SCENES = {
    "kick": (soccer_kick, 1.6, "a real CMU soccer kick (10_03) striking a ball"),
    "paddles": (three_paddles, 3.0, "three moving paddles keeping three balls in the air"),
}

__all__ = ["SCENES", "soccer_kick", "three_paddles"]
