"""The viewer's edits and controls: its handles, slider and keys, and what they (and tests) call
(a mixin of :class:`~torchhoi.viz.Viewer`).

A ball handle released at a place adds (once per ball and time) a :class:`~torchhoi.edit.BallTarget`
at the current time and takes one editor step toward the place; a body-part handle does the same
with a :class:`~torchhoi.edit.PartTarget` on the part its collider rides on. Pins, kept contacts
and grasps add their constraints; undo and redo move through the editor's history. Every edit ends
with :meth:`~torchhoi.viz.Viewer.refresh` (or a panel update), and a refused step is a message in
the panel, never an exception out of a callback.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from ..edit import BallTarget, Collision, EditError, PartTarget

__all__: list[str] = []

D = torch.float64


class _ViewerEdits:
    def _add_interaction(self) -> None:
        """The time slider, a handle per ball and per collider, and the keys."""
        p = self.plotter
        start, end = self.scene.start_time, self.editor.t_end
        self.slider = p.add_slider_widget(self.scrub, [start, end], value=self.time, title="time (s)",
                                          pointa=(0.25, 0.08), pointb=(0.95, 0.08), style="modern",
                                          interaction_event="always")
        self.handles = {}
        for name, ball in self.scene.balls.items():
            centre = self._ball_now(name)
            self.handles[name] = p.add_sphere_widget(lambda c, n=name: self.drag_ball(n, c), center=centre,
                                                     radius=ball.radius * 1.6, color="yellow",
                                                     interaction_event="end", test_callback=False,
                                                     theta_resolution=16, phi_resolution=10)
        self.part_handles = {}
        for name, collider in self.scene.colliders.items():  # body parts are dragged by their colliders
            point = collider.points[0]
            centre = point.state(torch.tensor(self.time, dtype=D)).position.detach().tolist()
            self.part_handles[name] = p.add_sphere_widget(lambda c, n=name: self.drag_part(n, c), center=centre,
                                                          radius=collider.radius * 1.3, color="lightgreen",
                                                          interaction_event="end", test_callback=False,
                                                          theta_resolution=16, phi_resolution=10)
        for key, fn in (("u", self.undo), ("r", self.redo), ("p", self.pin_selected), ("c", self.keep_next_contact),
                        ("g", self.grasp_next_contact), ("n", self.select_next_ball), ("space", self.toggle_play)):
            p.add_key_event(key, fn)

    def toggle_play(self) -> None:
        """Start or stop playback (the space bar)."""
        self.playing = not self.playing
        if self.playing:
            self.plotter.add_timer_event(max_steps=10_000, duration=33, callback=self._tick)

    def _tick(self, _step) -> None:
        if self.playing:
            t = self.time + 1 / 30
            self.scrub(self.scene.start_time if t > self.editor.t_end + 1e-9 else t)
            self.plotter.render()

    def drag_ball(self, ball: str, target: Tensor | Sequence[float]) -> None:
        """Drag ``ball`` at the current time toward ``target`` (x, y, z): one editor step."""
        name = f"drag:{ball}@{self.time:.4f}"
        target = [float(v) for v in target]
        if name not in self.editor.constraints:
            current = self._ball_now(ball)
            self.editor.add(BallTarget(name, ball=ball, time=self.time, target=current))
        self.selected = ball
        try:
            self.last_report = self.editor.step({name: target}, label=f"drag {ball}")
            self.message = ""
        except EditError as exc:
            self.message = f"refused: {exc}"
        self.refresh()

    def drag_part(self, collider: str, target: Tensor | Sequence[float]) -> None:
        """Drag the body part carrying ``collider`` (its first point) at the current time toward
        ``target``: one editor step on the character's motion."""
        point = self.scene.colliders[collider].points[0]
        character = next(n for n, m in self.scene.characters.items() if m is point.motion)
        joint = point.motion.skeleton.joint_names[point.joint]
        name = f"drag:{collider}@{self.time:.4f}"
        if name not in self.editor.constraints:
            with torch.no_grad():
                current = point.state(torch.tensor(self.time, dtype=D)).position.tolist()
            self.editor.add(PartTarget(name, character=character, joint=joint, part_offset=point.offset.tolist(),
                                      time=self.time, target=current))
        try:
            self.last_report = self.editor.step({name: [float(v) for v in target]}, label=f"drag {collider}")
            self.message = ""
        except EditError as exc:
            self.message = f"refused: {exc}"
        self.refresh()

    def select_next_ball(self) -> None:
        """Select the next ball (the one the pin key pins): the key ``n``."""
        names = list(self.scene.balls)
        if names:
            self.selected = names[(names.index(self.selected) + 1) % len(names)] if self.selected in names else names[0]
        self._update_panel()

    def pin_selected(self) -> None:
        """Pin the selected ball's position at the current time."""
        if self.selected is None:
            return
        x = self._ball_now(self.selected)
        self.editor.add(BallTarget(f"pin:{self.selected}@{self.time:.4f}", ball=self.selected, time=self.time, target=x))
        self._residuals = self.editor.residuals()
        self._update_panel()

    def _ball_now(self, ball: str) -> list[float]:
        """``ball``'s position at the current time."""
        return self.editor.ball_paths(torch.tensor([self.time], dtype=D))[ball][0].tolist()

    def _next_contact(self):
        """The selected ball's next contact with a body part after the current time, and which
        occurrence of that (kind, ball, collider) it is."""
        events = self.story.detected
        for e in events:
            if e.ball == self.selected and e.kind == "collider" and e.time >= self.time:
                same = [f for f in events if (f.kind, f.ball, f.other) == (e.kind, e.ball, e.other)]
                return e, same.index(e)
        return None, None

    def keep_next_contact(self) -> None:
        """Keep the selected ball's next contact with a body part (floating collision)."""
        e, k = self._next_contact()
        if e is None:
            self.message = f"{self.selected} has no contact after t = {self.time:.3f} s"
        else:
            self.editor.add(Collision(f"keep:{e.ball}/{e.other}#{k}", ball=e.ball, other=e.other, occurrence=k))
            self._residuals = self.editor.residuals()
        self._update_panel()

    def grasp_next_contact(self, hold: float = 0.25) -> None:
        """Turn the selected ball's next contact into a catch held ``hold`` seconds."""
        e, k = self._next_contact()
        if e is None:
            self.message = f"{self.selected} has no contact after t = {self.time:.3f} s"
            self._update_panel()
            return
        self.editor.add_grasp_at(f"grasp{len(self.scene.grasps)}", e.ball, e.other, hold=hold, occurrence=k)
        self.refresh()

    def undo(self) -> None:
        """Undo the last edit step and redraw (the key ``u``)."""
        self._history_move(self.editor.undo)

    def redo(self) -> None:
        """Redo the next edit step and redraw (the key ``r``)."""
        self._history_move(self.editor.redo)

    def _history_move(self, move) -> None:
        try:
            move()
        except EditError as exc:
            self.message = str(exc)
        self.refresh()

