"""A built-in scene's characters moved through the shipped pose prior (the sessions' "prior" runs).

Each character on the prior's rig gets ``fit_latent(prior, its motion, residual=True)``: the input
is kept exactly (however crude), the latent codes become controls (group
``characters.<name>.prior``, metric :func:`~torchhoi.motion.code_metric`: the smallest and
smoothest change of the motion the prior decodes), and the character's spline controls stay
controls at ``spline_weight`` times the cost, for the constraints the prior's changes cannot
meet. Characters on another rig (the DAZ kicker), or with no editable DOF the prior models,
keep their motion.
"""
from __future__ import annotations

from ..motion import PosePrior, code_metric, fit_latent, load_prior
from ..sim import Scene

__all__ = ["through_prior"]


def through_prior(scene: Scene, prior: PosePrior | None = None, *, spline_weight: float = 10.0, acceleration: float = 10.0,
                  knot_spacing: int = 12) -> list[str]:
    """Move ``scene``'s characters through ``prior`` (default the shipped one; see the module
    docstring); returns the names of the characters that now are."""
    prior = load_prior() if prior is None else prior
    moved = []
    for name, motion in list(scene.characters.items()):
        try:
            if prior.driven(motion.skeleton)[0].numel() == 0:
                continue  # nothing of it is the prior's to move
        except ValueError:
            continue  # another rig
        latent = fit_latent(prior, motion, knot_spacing=knot_spacing, residual=True)
        scene.replace_motion(name, latent)
        group = f"characters.{name}.motion"
        if group in scene.groups():
            scene.set_weight(group, spline_weight)
        scene.set_metric(f"characters.{name}.prior", code_metric(latent, acceleration=acceleration))
        moved.append(name)
    return moved
