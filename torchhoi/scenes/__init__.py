"""Built-in scenes (each from the public API only)."""
from .paddles import three_paddles

__all__ = ["three_paddles"]
