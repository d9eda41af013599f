"""``PosePrior``: a variational auto-encoder over a rig's body poses, and the one torchhoi ships.

Symbols: a pose's body DOFs ``y`` ``(D,)`` (every non-root joint's Euler channels, radians,
in the skeleton's own orders; the root, where the character stands and faces, is not modelled),
normalised as ``x = (y - mean) / std``; the encoder ``q(z | y) = N(mu(x), diag exp(logvar(x)))``,
the decoder ``y = mean + std * f(z)`` and the prior ``p(z) = N(0, I)`` on the code ``z`` ``(L,)``
(Kingma & Welling 2014; over poses as VPoser, Pavlakos et al. 2019). Both networks are
``Linear - Tanh - Linear - Tanh - Linear`` (tanh: smooth, so the motions it decodes have
continuous accelerations, and it has forward-mode rules to any order, which the editor's rows
take). :meth:`PosePrior.nll` is the pose's negative log-density under the model at its encoded
code, up to a constant: ``0.5 |(y - decode(mu)) / (sigma std)|^2 + 0.5 |mu|^2`` with the
reconstruction's ``sigma`` measured on held-out poses.

:func:`load_prior` loads the shipped checkpoint (``torchhoi/data/prior_cmu.pt``, trained by
``python tools/train_prior.py`` on the shipped CMU clips of the 31-joint rig; its ``report`` says
how it was trained and what it measured, held-out windows included). Motions are made from it by
:class:`~torchhoi.motion.LatentMotion` and :func:`~torchhoi.motion.fit_latent`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import torch
from torch import Tensor, nn

from ..skeleton import Skeleton

__all__ = ["PosePrior", "load_prior", "SHIPPED_PRIOR"]

#: the shipped checkpoint (see the module docstring)
SHIPPED_PRIOR = Path(__file__).resolve().parent.parent / "data" / "prior_cmu.pt"


def _mlp(inputs: int, width: int, outputs: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inputs, width), nn.Tanh(), nn.Linear(width, width), nn.Tanh(),
                         nn.Linear(width, outputs))


class PosePrior(nn.Module):
    """A pose VAE (see the module docstring).

    Args:
        dof_names: the modelled DOFs, ``"<joint>.<channel>"`` as :attr:`Skeleton.dof_names` spells them.
        latent: the code's size ``L``.
        width: the networks' hidden width.
        mean, std: ``(D,)`` the data's normalisation.
        sigma: the reconstruction's standard deviation in normalised units (for :meth:`nll`).
        report: what training measured (kept with the checkpoint).
    """

    def __init__(self, dof_names: Sequence[str], latent: int, width: int, mean: Tensor, std: Tensor, *,
                 sigma: float = 1.0, report: dict | None = None) -> None:
        super().__init__()
        self.dof_names = list(dof_names)
        D = len(self.dof_names)
        if latent < 1 or width < 1 or D < 1:
            raise ValueError(f"need latent >= 1, width >= 1 and some DOFs, got {latent}, {width}, {D}")
        mean, std = torch.as_tensor(mean, dtype=torch.float64), torch.as_tensor(std, dtype=torch.float64)
        if mean.shape != (D,) or std.shape != (D,) or not bool((std > 0).all()):
            raise ValueError(f"mean and std must be ({D},) with std > 0")
        self.latent_size, self.width, self.sigma = int(latent), int(width), float(sigma)
        self.report = dict(report or {})
        self.register_buffer("mean", mean.clone())
        self.register_buffer("std", std.clone())
        self.encoder = _mlp(D, width, 2 * latent).double()
        self.decoder = _mlp(latent, width, D).double()

    @property
    def n_dofs(self) -> int:
        """``D``, the number of modelled DOFs."""
        return len(self.dof_names)

    def modelled_dofs(self, skeleton: Skeleton) -> Tensor:
        """Indices ``(D,)`` of the modelled DOFs in ``skeleton``'s layout; ``ValueError`` naming
        the first one the skeleton lacks (another rig)."""
        index = {name: i for i, name in enumerate(skeleton.dof_names)}
        missing = [n for n in self.dof_names if n not in index]
        if missing:
            raise ValueError(f"the prior models DOFs this skeleton does not have ({len(missing)}, e.g. {missing[0]!r}): "
                             "it was trained on another rig")
        return torch.tensor([index[n] for n in self.dof_names], dtype=torch.long, device=skeleton.editable.device)

    def driven(self, skeleton: Skeleton) -> tuple[Tensor, Tensor]:
        """The modelled DOFs an edit may move: their decoder outputs ``(M,)`` and their indices in
        ``skeleton``'s layout ``(M,)`` (modelled and editable; ``ValueError`` for another rig)."""
        modelled = self.modelled_dofs(skeleton)
        outputs = torch.nonzero(skeleton.editable.to(modelled.device)[modelled]).flatten()
        return outputs, modelled[outputs]

    def encode(self, y: Tensor) -> tuple[Tensor, Tensor]:
        """``(mu, logvar)`` ``(..., L)`` of body DOFs ``y`` ``(..., D)``."""
        out = self.encoder((y - self.mean.to(y.dtype)) / self.std.to(y.dtype))
        return out[..., :self.latent_size], out[..., self.latent_size:]

    def decode(self, z: Tensor) -> Tensor:
        """Body DOFs ``(..., D)`` of codes ``z`` ``(..., L)``."""
        return self.mean.to(z.dtype) + self.std.to(z.dtype) * self.decoder(z)

    def decode_with_rate(self, z: Tensor, z_dot: Tensor) -> tuple[Tensor, Tensor]:
        """``(decode(z), d decode(z)[z_dot])``: the body DOFs and their rate along a latent path
        with rate ``z_dot``, forward mode by hand through the tanh layers
        (``a = W x + b``, ``x' = tanh(a)``, ``dx' = (1 - x'^2) W dx``; the same numbers as
        ``torch.func.jvp`` to roundoff, tested, without its per-call cost)."""
        layers = list(self.decoder)
        x, dx = z, z_dot
        for k in range(0, len(layers), 2):
            linear = layers[k]
            x, dx = linear(x), dx @ linear.weight.T.to(dx.dtype)
            if k + 1 < len(layers):
                x = torch.tanh(x)
                dx = (1 - x * x) * dx
        std = self.std.to(z.dtype)
        return self.mean.to(z.dtype) + std * x, std * dx

    def nll(self, y: Tensor) -> Tensor:
        """Per pose ``(...)``: its negative log-density at its encoded code, up to a constant (see
        the module docstring); the data's poses' 99th percentile is ``report["nll_p99"]``."""
        mu, _ = self.encode(y)
        r = (y - self.decode(mu)) / (self.std.to(y.dtype) * self.sigma)
        return 0.5 * r.pow(2).sum(-1) + 0.5 * mu.pow(2).sum(-1)

    def save(self, path: str | Path) -> Path:
        """Write the prior (weights, normalisation, DOF names, report) to ``path`` atomically."""
        import json

        from .._files import atomic_write

        path = Path(path)
        report = json.loads(json.dumps(self.report, default=str))  # plain types: loadable with weights_only
        blob = {"format": "torchhoi.PosePrior/1", "dof_names": self.dof_names, "latent": self.latent_size,
                "width": self.width, "sigma": self.sigma, "report": report,
                "state": {k: v.detach().cpu() for k, v in self.state_dict().items()}}
        atomic_write(path, lambda tmp: torch.save(blob, tmp))
        return path

    @classmethod
    def load(cls, path: str | Path) -> "PosePrior":
        """Read a prior written by :meth:`save` (weights only: no code runs on loading)."""
        blob = torch.load(Path(path), map_location="cpu", weights_only=True)
        if not isinstance(blob, dict) or blob.get("format") != "torchhoi.PosePrior/1":
            raise ValueError(f"{path}: not a torchhoi PosePrior checkpoint")
        state = blob["state"]
        prior = cls(blob["dof_names"], blob["latent"], blob["width"], state["mean"], state["std"],
                    sigma=blob["sigma"], report=blob["report"])
        prior.load_state_dict(state)
        return prior.requires_grad_(False)

    def extra_repr(self) -> str:
        return f"dofs={self.n_dofs}, latent={self.latent_size}, width={self.width}"


def load_prior(path: str | Path | None = None) -> PosePrior:
    """The shipped pose prior (or the one at ``path``), frozen.

    >>> prior = load_prior()
    >>> prior.n_dofs, prior.latent_size
    (90, 16)
    """
    path = SHIPPED_PRIOR if path is None else Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no prior checkpoint at {path}: train one with python tools/train_prior.py")
    return PosePrior.load(path)
