"""The built-in three-paddle scene: many contacts, all controls, a Jacobian that matches FD."""
import pytest
import torch
from torch.func import jacrev

from torchhoi.scenes import three_paddles
from torchhoi.sim import simulate

D = torch.float64


def test_three_paddles_has_many_contacts_and_a_correct_jacobian():
    scene = three_paddles(1.6)
    traj = simulate(scene, 1.6)
    contacts = [o for k, b, o in traj.signature if k == "collider"]
    assert len(contacts) >= 12 and set(contacts) == {"paddle0", "paddle1", "paddle2"}
    u = scene.flatten()
    assert u.numel() > 150
    t = torch.tensor([1.55], dtype=D)

    def rows(u):
        tr = torch.func.functional_call(scene, scene.unflatten(u), (1.6,))
        assert tr.signature == traj.signature
        return torch.stack([tr.state(b, t).position[0] for b in scene.balls]).reshape(-1)

    J = jacrev(rows)(u)
    columns = torch.argsort(J.abs().amax(0), descending=True)[:12]  # the most sensitive controls
    eps = 1e-7
    for c in columns.tolist():
        e = torch.zeros_like(u)
        e[c] = eps
        with torch.no_grad():
            fd = (rows(u + e) - rows(u - e)) / (2 * eps)
        assert (fd - J[:, c]).abs().max() <= 1e-6 * J[:, c].abs().max()


def test_chatter_on_a_moving_part_is_reported():
    scene = three_paddles(3.0)
    for c in scene.colliders.values():
        with torch.no_grad():
            c.restitution.fill_(0.5)  # the balls come to rest on the paddles
    with pytest.raises(RuntimeError, match="coming to rest on collider"):
        simulate(scene, 3.0)
