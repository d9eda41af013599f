"""``Scene``: characters, balls, planes, colliders and grasps; its parameters are the control u.

The scene is an ``nn.Module`` whose parameters, in named groups, are the paper's control vector
``u = {alpha, c, c', u_r}``: each character's motion parameters (spline control points, blend
weights, time warps), each ball's initial state and restitution, plane normals and offsets,
collider restitutions, grasp timings. Each group has a weight (the diagonal metric ``D`` of the
edit) and can be frozen; :meth:`Scene.flatten` / :meth:`Scene.unflatten` map the unfrozen
parameters to and from one flat vector for ``torch.func.functional_call``. ``scene(t_end)``
simulates (see :mod:`torchhoi.sim.simulate`).
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Iterable, Sequence

import torch
from torch import Tensor, nn

from .._functional import submodule_at
from ..motion import BodyPart, MotionModel
from .bodies import Ball, CapsuleCollider, Plane, SphereCollider, _parameter

if TYPE_CHECKING:
    from .trajectory import Trajectory

__all__ = ["Scene", "Grasp"]


class Grasp(nn.Module):
    """A ball held by a collider's first point (a hand).

    Either held from the scene's start (``release_time`` given: the ball rides at ``offset`` in the
    part's frame until then), or caught at its first contact with the collider after
    ``catch_after`` seconds and held for ``hold`` seconds. ``release_time``, ``hold`` and
    ``offset`` are parameters (group ``grasps.<name>.timing`` / ``.offset``).
    """

    def __init__(self, ball: str, collider: str, *, release_time: float | None = None, hold: float | None = None,
                 catch_after: float = 0.0, offset: Tensor | Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        super().__init__()
        if (release_time is None) == (hold is None):
            raise ValueError("give exactly one of release_time (held from the start) or hold (caught, then held)")
        self.ball = ball
        self.collider = collider
        self.held_from_start = release_time is not None
        self.catch_after = float(catch_after)
        if self.held_from_start:
            self.release_time = _parameter(release_time, (), "grasp release_time")
            self.offset = _parameter(offset, (3,), "grasp offset")
        else:
            if not hold > 0:
                raise ValueError(f"hold must be positive, got {hold!r}")
            self.hold = _parameter(hold, (), "grasp hold")


class Scene(nn.Module):
    """The whole scene; build it with the ``add_*`` methods.

    Args:
        gravity: ``(3,)`` m/s^2 (a buffer; +Y up by convention).
        start_time: when the balls' initial states hold.

    >>> import torchhoi
    >>> scene = torchhoi.Scene()
    >>> ball = scene.add_ball("ball", torchhoi.Ball([0.0, 1.0, 0.0], [0.3, 0.0, 0.0]))
    >>> ground = scene.add_plane("ground", torchhoi.Plane())
    >>> scene.control_names()[:3]
    ['balls.ball.position', 'balls.ball.velocity', 'balls.ball.spin']
    """

    def __init__(self, *, gravity: Tensor | Sequence[float] = (0.0, -9.81, 0.0), start_time: float = 0.0) -> None:
        super().__init__()
        self.register_buffer("gravity", torch.as_tensor(gravity, dtype=torch.float64).clone())
        self.start_time = float(start_time)
        self.characters = nn.ModuleDict()
        self.balls = nn.ModuleDict()
        self.planes = nn.ModuleDict()
        self.colliders = nn.ModuleDict()
        self.grasps = nn.ModuleDict()
        self._weights: dict[str, float] = {}
        self._frozen: set[str] = set()
        self._excluded: set[frozenset[str]] = set()
        #: m a released ball must move away from the hand that let it go before they can collide
        #: again (a crude throwing motion's hand follows through after the release).
        self.release_separation = 1e-3

    # ------------------------------------------------------------------ building
    def _changed(self) -> None:
        """Forget the cached layout of u (a part, a grasp or a frozen group was added or removed)."""
        self.__dict__["_layout"] = None

    def __getstate__(self) -> dict:
        """Pickled without the cached layout of u (derived; versions of torchhoi cache different
        things): it is made again on first use."""
        state = self.__dict__.copy()
        state["_layout"] = None
        return state

    def _check_name(self, name: str) -> None:
        self._changed()
        if not name or "." in name:
            raise ValueError(f"names must be non-empty and contain no '.', got {name!r}")
        for table in (self.characters, self.balls, self.planes, self.colliders, self.grasps):
            if name in table:
                raise ValueError(f"name {name!r} is already used in the scene")

    def add_character(self, name: str, motion: MotionModel) -> MotionModel:
        """Add a character: a motion model (its parameters join the controls as
        ``characters.<name>.*``). Names are unique across all parts of the scene. Returns ``motion``.
        """
        self._check_name(name)
        self.characters[name] = motion
        return motion

    def replace_motion(self, character: str, motion: MotionModel) -> MotionModel:
        """Give ``character`` another motion model (a learned prior fitted to the same clip, a
        user's own): every collider point riding on its old motion moves to the joint of the
        same name on the new one (offsets and rotations kept). Raises ``ValueError`` naming a
        joint the new skeleton lacks, before anything changes. Returns ``motion``."""
        if character not in self.characters:
            raise KeyError(f"no character {character!r}; characters: {', '.join(self.characters)}")
        if not isinstance(motion, MotionModel):
            raise TypeError(f"motion must be a MotionModel, got {type(motion).__name__}")
        old = self.characters[character]
        names = motion.skeleton.joint_names
        moved = {}
        for cname, collider in self.colliders.items():
            for k, point in enumerate(collider.points):
                if point.motion is old:
                    joint = old.skeleton.joint_names[point.joint]
                    if joint not in names:
                        raise ValueError(f"collider {cname!r} rides on joint {joint!r} of {character!r}, which the new "
                                         f"motion's skeleton does not have")
                    moved[(cname, k)] = BodyPart(motion, names.index(joint), point.offset, point.rotation, point.name)
        for (cname, k), point in moved.items():
            self.colliders[cname].points[k] = point
        self._changed()
        self.characters[character] = motion
        return motion

    def add_ball(self, name: str, ball: Ball) -> Ball:
        """Add a ball (its state and restitution join the controls as ``balls.<name>.*``).
        Returns ``ball``.
        """
        self._check_name(name)
        self.balls[name] = ball
        return ball

    def add_plane(self, name: str, plane: Plane) -> Plane:
        """Add a plane ``n . x = offset`` (its normal, offset and restitution join the controls
        as ``planes.<name>.*``). Returns ``plane``.
        """
        self._check_name(name)
        self.planes[name] = plane
        return plane

    def add_collider(self, name: str, collider: SphereCollider | CapsuleCollider) -> nn.Module:
        """Add a collider on body-part points of characters already in the scene (a sphere, a
        capsule, a box). Returns ``collider``.
        """
        self._check_name(name)
        motions = [m for m in self.characters.values()]
        for p in collider.points:
            if not any(p.motion is m for m in motions):
                raise ValueError(f"collider {name!r} rides on a motion that is not a character of the scene; "
                                 "add the character first")
        self.colliders[name] = collider
        return collider

    def add_grasp(self, name: str, grasp: Grasp) -> Grasp:
        """Add a grasp: ``grasp.ball`` held by ``grasp.collider`` (from the start until its
        release time, or from its first contact after ``catch_after`` for ``hold`` seconds). Returns ``grasp``.
        """
        self._check_name(name)
        if grasp.ball not in self.balls:
            raise KeyError(f"grasp {name!r}: no ball {grasp.ball!r}")
        if grasp.collider not in self.colliders:
            raise KeyError(f"grasp {name!r}: no collider {grasp.collider!r}")
        self.grasps[name] = grasp
        return grasp

    def exclude_pair(self, a: str, b: str) -> None:
        """Never let ``a`` and ``b`` (ball, plane or collider names) collide."""
        self._excluded.add(frozenset((a, b)))

    def allow_pair(self, a: str, b: str) -> None:
        """Let ``a`` and ``b`` collide again (undoes :meth:`exclude_pair`)."""
        self._excluded.discard(frozenset((a, b)))

    def collides(self, a: str, b: str) -> bool:
        """Whether parts ``a`` and ``b`` may collide (not excluded by :meth:`exclude_pair`)."""
        # (detection asks ~14,000 times an edit step of a 64-ball box, which excludes nothing:
        # the frozenset is then not made)
        return not self._excluded or frozenset((a, b)) not in self._excluded

    def structure(self) -> tuple:
        """What detection depends on besides parameter values: the names of balls, planes,
        colliders and grasps, the excluded pairs and the frozen groups (hashable, for caches)."""
        return (tuple(self.balls), tuple(self.planes), tuple(self.colliders), tuple(self.grasps),
                frozenset(self._excluded), frozenset(self._frozen), getattr(self, "release_separation", 1e-3))

    @property
    def end_time(self) -> float:
        """The earliest end of the characters' motions (the scene's natural horizon)."""
        ends = [m.time_range[1] for m in self.characters.values()]
        return min(ends) if ends else self.start_time + 5.0

    # ------------------------------------------------------------------ groups and u
    @staticmethod
    def group_of(parameter: str) -> str:
        """The group a parameter belongs to, e.g. ``balls.b1.state`` or ``characters.juggler.motion``."""
        parts = parameter.split(".")
        kind, owner, leaf = parts[0], parts[1], parts[-1]
        if kind == "characters":
            if leaf == "alpha_param":
                return f"characters.{owner}.blend"
            if "warps" in parts or leaf in ("target_start", "log_increments"):
                return f"characters.{owner}.timing"
            if leaf == "codes":
                return f"characters.{owner}.prior"
            return f"characters.{owner}.motion"
        if kind == "balls":
            return f"balls.{owner}.{'restitution' if leaf == 'restitution' else 'state'}"
        if kind == "planes":
            return f"planes.{owner}.{'restitution' if leaf == 'restitution' else 'geometry'}"
        if kind == "grasps":
            return f"grasps.{owner}.{'offset' if leaf == 'offset' else 'timing'}"
        return f"{kind}.{owner}.{leaf}"

    def groups(self) -> dict[str, list[str]]:
        """Group name -> names of the trainable parameters in it (frozen groups included)."""
        out: dict[str, list[str]] = {}
        for name, p in self.named_parameters():
            if p.requires_grad:
                out.setdefault(self.group_of(name), []).append(name)
        return out

    def weight(self, group: str) -> float:
        """``group``'s weight in the edit's metric (1 unless set)."""
        return self._weights.get(group, 1.0)

    def set_weight(self, group: str, weight: float) -> None:
        """Weight of ``group`` in the edit's metric ``D`` (larger = more expensive to change)."""
        if group not in self.groups():
            raise KeyError(f"no group {group!r}; groups: {', '.join(self.groups())}")
        if not weight > 0:
            raise ValueError(f"weights must be positive, got {weight!r}")
        self._weights[group] = float(weight)
        self._changed()

    def set_metric(self, group: str, matrix: Tensor | None) -> None:
        """A dense metric block for ``group``: the edit then measures a change ``du_g`` of the
        group's entries of ``u`` (in :meth:`control_slices` order) as ``weight * du_g^T M du_g``
        instead of ``weight * |du_g|^2`` (e.g. a learned prior's
        :func:`~torchhoi.motion.pullback_metric` on its latent code). ``matrix`` ``(k, k)``
        symmetric positive definite, ``k`` the group's size; None goes back to the identity."""
        groups = self.groups()
        if group not in groups:
            raise KeyError(f"no group {group!r}; groups: {', '.join(groups)}")
        blocks = self.__dict__.setdefault("_metric_blocks", {})
        if matrix is None:
            blocks.pop(group, None)
            self._changed()
            return
        M = torch.as_tensor(matrix, dtype=torch.float64)
        size = sum(self.get_parameter(n).numel() for n in groups[group])
        if M.shape != (size, size):
            raise ValueError(f"group {group!r} has {size} entries in u: its metric must be ({size}, {size}), "
                             f"got {tuple(M.shape)}")
        if not bool(torch.isfinite(M).all()) or not torch.allclose(M, M.T, rtol=1e-10, atol=1e-12 * float(M.abs().max())):
            raise ValueError(f"the metric of {group!r} must be finite and symmetric")
        if int(torch.linalg.cholesky_ex(M).info) != 0:
            raise ValueError(f"the metric of {group!r} must be positive definite (its Cholesky factorisation failed)")
        blocks[group] = M.clone()
        self._changed()

    def metric_blocks(self) -> list[tuple[int, int, Tensor]]:
        """``(start, stop, weight * M)`` on ``u[start:stop]`` for the unfrozen groups given a dense
        metric by :meth:`set_metric` (they replace :meth:`metric`'s diagonal there)."""
        blocks = self.__dict__.get("_metric_blocks") or {}
        if not blocks:
            return []
        slices, groups = self.control_slices(), self.groups()
        out = []
        for group, M in blocks.items():
            names = [n for n in groups.get(group, []) if n in slices]
            if names:
                out.append((slices[names[0]].start, slices[names[-1]].stop, self._weights.get(group, 1.0) * M))
        return out

    def get_extra_state(self) -> dict:
        """The edit state that is not a tensor of a part, carried by :meth:`state_dict` (key
        ``_extra_state``): frozen groups, group weights, dense metric blocks, excluded pairs and
        the release separation. No caches: loading it into a freshly built scene of the same
        layout gives the same controls ``u``, metric and collision pairs."""
        return {"frozen": sorted(self._frozen), "weights": dict(sorted(self._weights.items())),
                "metric_blocks": {g: M.clone() for g, M in sorted((self.__dict__.get("_metric_blocks") or {}).items())},
                "excluded": sorted(sorted(pair) for pair in self._excluded),
                "release_separation": float(getattr(self, "release_separation", 1e-3))}

    def set_extra_state(self, state: dict) -> None:
        """Restore :meth:`get_extra_state` (through :meth:`load_state_dict`), checked against this
        scene's parts: a group or name it does not have is refused, and nothing changes then."""
        if not isinstance(state, dict) or not {"frozen", "weights", "excluded"} <= set(state):
            raise ValueError("a scene's extra state is a dict with 'frozen', 'weights' and 'excluded' "
                             f"(got {type(state).__name__}{' with ' + ', '.join(map(str, state)) if isinstance(state, dict) else ''})")
        groups = self.groups()
        names = {*self.balls, *self.planes, *self.colliders}
        for g in [*state["frozen"], *state["weights"], *state.get("metric_blocks", {})]:
            if g not in groups:
                raise KeyError(f"the state names group {g!r}, which this scene does not have; groups: {', '.join(groups)}")
        for pair in state["excluded"]:
            if len(pair) != 2 or not set(pair) <= names:
                raise KeyError(f"the state excludes the pair {tuple(pair)!r}, not two of this scene's bodies")
        for g, w in state["weights"].items():
            if not float(w) > 0:
                raise ValueError(f"the state's weight of {g!r} must be positive, got {w!r}")
        old = (set(self._frozen), dict(self._weights), dict(self.__dict__.get("_metric_blocks") or {}), set(self._excluded))
        try:
            self._frozen = set(state["frozen"])
            self._weights = {g: float(w) for g, w in state["weights"].items()}
            self.__dict__["_metric_blocks"] = {}
            for g, M in state.get("metric_blocks", {}).items():
                self.set_metric(g, M)
            self._excluded = {frozenset(pair) for pair in state["excluded"]}
        except Exception:
            self._frozen, self._weights, self.__dict__["_metric_blocks"], self._excluded = old
            raise
        self.release_separation = float(state.get("release_separation", 1e-3))
        self._changed()

    def freeze(self, *groups: str) -> None:
        """Take parameter groups out of the controls (``"balls.b1"``, ``"characters.juggler.control"``,
        ...; :meth:`groups` lists them): the editor then leaves them as they are.
        """
        known = self.groups()
        for g in groups:
            if g not in known:
                raise KeyError(f"no group {g!r}; groups: {', '.join(known)}")
            self._frozen.add(g)
        self._changed()

    def unfreeze(self, *groups: str) -> None:
        """Put frozen groups back into the controls."""
        self._frozen.difference_update(groups)
        self._changed()

    def control_names(self) -> list[str]:
        """Unfrozen parameter names, in the order of the flat control vector (cached until a part
        is added or a group is frozen or unfrozen)."""
        layout = self.__dict__.get("_layout")
        if layout is None or len(layout) != 4:  # (or a scene pickled by an older version)
            names = [n for g, names in self.groups().items() if g not in self._frozen for n in names]
            params = dict(self.named_parameters())
            # names, sizes, shapes, and a dict for what is derived from them (the metric)
            layout = (names, [params[n].numel() for n in names], [tuple(params[n].shape) for n in names], {})
            self.__dict__["_layout"] = layout
        return list(layout[0])

    def control_slices(self) -> dict[str, slice]:
        """``{name: slice of u}`` for the unfrozen parameters, in the layout of :meth:`flatten`."""
        out, offset = {}, 0
        for name, size in zip(self.control_names(), self.__dict__["_layout"][1]):
            out[name] = slice(offset, offset + size)
            offset += size
        return out

    def control_parameters(self) -> dict[str, Tensor]:
        """``{name: parameter}`` of the controls, in ``u``'s order, each read from its module's
        parameter table by its path (what ``named_parameters()`` yields for it, swapped tensors
        inside a functional call too): a traversal of the module tree cost ~46 us on the juggling
        scene, ``get_parameter`` ~10 us a name, and an edit step asks about ten times."""
        names = self.control_names()
        derived = self.__dict__["_layout"][3]
        paths = derived.get("paths") or derived.setdefault("paths", [n.split(".") for n in names])
        out = {}
        for name, path in zip(names, paths):
            try:
                out[name] = submodule_at(self, path[:-1])._parameters[path[-1]]
            except (KeyError, AttributeError):
                out[name] = None
            if out[name] is None:
                raise KeyError(f"no parameter {name!r}: the scene changed without its layout knowing")
        return out

    def flatten(self) -> Tensor:
        """The flat control vector ``u`` (detached) of the unfrozen parameters."""
        params = self.control_parameters()
        if not params:
            return torch.zeros(0, dtype=torch.float64)
        return torch.cat([p.detach().reshape(-1).to(torch.float64) for p in params.values()])

    def unflatten(self, u: Tensor) -> dict[str, Tensor]:
        """``{name: tensor}`` for :func:`torch.func.functional_call` from a flat ``u``."""
        names = self.control_names()
        _, sizes, shapes, _ = self.__dict__["_layout"]
        if u.shape[-1] != sum(sizes):
            raise ValueError(f"u has {u.shape[-1]} entries, the unfrozen parameters need {sum(sizes)}")
        # one split, not a slice per parameter: a slice's backward is a zero tensor of u's size,
        # filled, copied into and summed once per parameter (under jacrev, per row too)
        return {n: piece.reshape(shape) for n, piece, shape in zip(names, u.split(sizes, -1), shapes)}

    def metric(self) -> Tensor:
        """Diagonal of ``D`` over the flat ``u``: each entry gets its group's weight (default 1;
        cached with the layout, which :meth:`set_weight` forgets)."""
        names = self.control_names()
        derived = self.__dict__["_layout"][3]
        if "metric" not in derived:
            weights = [torch.full((size,), self._weights.get(self.group_of(n), 1.0), dtype=torch.float64)
                       for n, size in zip(names, self.__dict__["_layout"][1])]
            derived["metric"] = torch.cat(weights) if weights else torch.zeros(0, dtype=torch.float64)
        return derived["metric"].clone()

    def restitution_columns(self) -> list[tuple[int, str]]:
        """``(index in u, name)`` of every editable coefficient of restitution: the controls
        with bounds (``0 <= e <= 1``; above 1 a bounce gains energy), which the editor holds."""
        names = self.control_names()
        derived = self.__dict__["_layout"][3]
        if "restitution" not in derived:
            out, offset = [], 0
            for n, size in zip(names, self.__dict__["_layout"][1]):
                if n.endswith(".restitution"):
                    out.append((offset, n))
                offset += size
            derived["restitution"] = out
        return list(derived["restitution"])

    def forward(self, t_end: float | None = None, **options: Any) -> Trajectory:
        """Simulate to ``t_end`` (default :attr:`end_time`); see :func:`torchhoi.sim.simulate`."""
        from .simulate import simulate
        return simulate(self, t_end, **options)

    def body_parts(self) -> Iterable[BodyPart]:
        """Every body-part point the colliders ride on, collider by collider."""
        for c in self.colliders.values():
            yield from c.points
