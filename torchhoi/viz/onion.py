"""Onion-skin frames: translucent copies of each shaded body at times around the shown one, the
motion's path through time in one picture (before/after figures, a throw's wind-up).

:class:`_OnionSkins` (a mixin of :class:`~torchhoi.viz.Viewer`): :meth:`onion_skin` adds, per
shaded character, one :class:`~torchhoi.viz.body.BodyMesh` per time offset, fading with its
distance from the shown time, posed from the current (edited) motion whenever the time changes
or an edit lands; ``onion_skin(())`` removes them.
"""
from __future__ import annotations

from typing import Sequence

import torch

from .body import BodyMesh

__all__: list[str] = []


class _OnionSkins:
    """Onion-skin frames (see the module docstring)."""

    def onion_skin(self, offsets: Sequence[float] = (-0.3, -0.15, 0.15, 0.3), *, opacity: float = 0.25) -> None:
        """Draw each shaded body again at ``time + offset`` for every offset (s; none: remove
        them), the nearest at ``opacity``, fading linearly to a third of it at the farthest."""
        offsets = [float(o) for o in offsets]
        if any(o == 0.0 for o in offsets):
            raise ValueError("an onion-skin offset of 0 is the body itself")
        if not 0.0 < opacity <= 1.0:
            raise ValueError(f"opacity must be in (0, 1], got {opacity!r}")
        for key in list(getattr(self, "onion", {})):
            self.plotter.remove_actor(f"onion:{key[0]}:{key[1]:+.4f}", render=False)
        self.onion: dict[tuple[str, float], BodyMesh] = {}
        near, far = min((abs(o) for o in offsets), default=0.0), max((abs(o) for o in offsets), default=1.0)
        for name in self.bodies:
            for o in offsets:
                figure = BodyMesh(self.scene.characters[name].skeleton)
                self.onion[(name, o)] = figure
                fade = opacity * (1.0 - (2.0 / 3.0) * (abs(o) - near) / far)
                self.plotter.add_mesh(figure.mesh, color="#7f95b5", opacity=fade, smooth_shading=True, culling="back",
                                      name=f"onion:{name}:{o:+.4f}", reset_camera=False)
        self._pose_onion()

    def _pose_onion(self) -> None:
        """Pose the onion-skin bodies around the viewer's time (within the scene's horizon)."""
        onion = getattr(self, "onion", {})
        if not onion:
            return
        lo, hi = self.scene.start_time, self.editor.t_end
        by_character: dict[str, list] = {}
        for (name, o), figure in onion.items():
            by_character.setdefault(name, []).append((min(max(self.time + o, lo), hi), figure))
        with torch.no_grad():
            for name, copies in by_character.items():  # one kinematics pass per character for all its copies
                frames = self.scene.characters[name].kinematics(torch.tensor([t for t, _ in copies],
                                                                              dtype=torch.float64),
                                                                 with_velocity=False)
                positions, rotations = frames.positions.numpy(), frames.rotations.numpy()
                for k, (_, figure) in enumerate(copies):
                    figure.pose(positions[k], rotations[k])
