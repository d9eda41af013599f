"""Motion models: differentiable maps from time to a skeleton's DOFs, and the body parts on them."""
from .base import MotionModel
from .angles import euler_filter, match_branches, unwrap_angles
from .blend import BlendMotion, align_clip
from .body_part import BodyPart, BodyPartState, body_part_states
from .key_poses import key_pose_clip, key_pose_motion
from .foot_skating import FootSkating, FootSkatingCleanup, foot_parts, measure_foot_skating, remove_foot_skating
from .latent_motion import LatentMotion, code_metric, fit_latent
from .naturalness import DATA_RANGE, JOINT_RANGES, Naturalness, joint_motion, max_joint_change_deg, naturalness
from .pose_prior import PosePrior, load_prior
from .prior import DecoderMotion, TimeRangeWarning, pullback_metric
from .prior_training import PoseData, heldout_error, pose_data, train_pose_prior
from .rotation_outputs import RotationLayout, six_d_to_matrix
from .rotation_orders import choose_rotation_orders, reorder_rotations
from .spline import SplineMotion
from .warp import TimeWarp

__all__ = [
    "BlendMotion",
    "DATA_RANGE",
    "JOINT_RANGES",
    "BodyPart",
    "BodyPartState",
    "DecoderMotion",
    "FootSkating",
    "FootSkatingCleanup",
    "LatentMotion",
    "MotionModel",
    "Naturalness",
    "PoseData",
    "PosePrior",
    "RotationLayout",
    "SplineMotion",
    "TimeRangeWarning",
    "TimeWarp",
    "align_clip",
    "body_part_states",
    "choose_rotation_orders",
    "code_metric",
    "euler_filter",
    "fit_latent",
    "foot_parts",
    "heldout_error",
    "joint_motion",
    "key_pose_clip",
    "key_pose_motion",
    "load_prior",
    "match_branches",
    "max_joint_change_deg",
    "measure_foot_skating",
    "naturalness",
    "pose_data",
    "pullback_metric",
    "remove_foot_skating",
    "reorder_rotations",
    "six_d_to_matrix",
    "train_pose_prior",
    "unwrap_angles",
]
