"""Motion models: differentiable maps from time to a skeleton's DOFs, and the body parts on them."""
from .base import MotionModel
from .angles import euler_filter, unwrap_angles
from .rotation_orders import choose_rotation_orders, reorder_rotations
from .spline import SplineMotion

__all__ = ["MotionModel", "SplineMotion", "choose_rotation_orders", "euler_filter", "reorder_rotations",
           "unwrap_angles"]
