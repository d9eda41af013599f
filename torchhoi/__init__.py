"""torchhoi: interactive, physically coupled editing of human motion and the objects it touches.

A differentiable PyTorch re-implementation and extension of Jain & Liu, "Interactive Synthesis of
Human-Object Interaction" (SCA 2009). Conventions (see ``docs/conventions.md``): SI units, +Y up,
quaternions (w, x, y, z), BVH Euler channels per joint in file order, float64 on the solver path.

The stable surface::

    skeleton, clip = torchhoi.read_bvh(path, scale=torchhoi.CMU_UNIT)
    frames = skeleton.forward_kinematics(clip.dofs)   # positions (F, J, 3), rotations (F, J, 3, 3)
    torchhoi.write_bvh(path, skeleton, clip)
"""
from . import data, rotations
from .bvh import CENTIMETRE, CMU_UNIT, INCH, BVHError, Clip, UnitsWarning, format_bvh, parse_bvh, read_bvh, write_bvh
from .skeleton import JointFrames, Skeleton

__version__ = "0.1.0"

__all__ = [
    "BVHError",
    "CENTIMETRE",
    "CMU_UNIT",
    "INCH",
    "Clip",
    "JointFrames",
    "Skeleton",
    "data",
    "format_bvh",
    "parse_bvh",
    "read_bvh",
    "rotations",
    "write_bvh",
]
