"""Body parts and props, the learned-prior motion model, and foot skating."""
import math

import pytest
import torch
from torch.func import jacrev, vmap

import torchhoi
from torchhoi.motion import (BodyPart, DecoderMotion, SplineMotion, body_part_states, foot_parts,
                             measure_foot_skating, pullback_metric, remove_foot_skating)
from torchhoi.rotations import angular_velocity_from_matrices

D = torch.float64


@pytest.fixture(scope="module")
def pitch():
    skel, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_124_01_baseball_pitch.bvh"), scale=torchhoi.CMU_UNIT,
                                   drop_first_frame=True)
    return skel, clip, SplineMotion.fit(skel, clip)


def central(f, t, eps=1e-6):
    return (f(t + eps) - f(t - eps)) / (2 * eps)


def test_body_part_velocities_match_central_differences(pitch):
    skel, clip, motion = pitch
    hand = BodyPart.on(motion, "RightHand", [0.0, -0.1, 0.05])
    bat = hand.attach([0.0, -0.4, 0.0], torch.tensor([math.cos(0.3), math.sin(0.3), 0.0, 0.0]), name="bat tip")
    t = torch.linspace(3.2, 3.9, 15, dtype=D)  # around the release, where the hand moves ~10 m/s
    for part in (hand, bat):
        with torch.no_grad():
            s = part.state(t)
            dx = central(lambda x: part.state(x).position, t)
            dR = central(lambda x: part.state(x).rotation, t)
        rel = (s.velocity - dx).norm(dim=-1) / dx.norm(dim=-1)
        assert rel.max() < 1e-6, (part.name, rel.max())
        w = angular_velocity_from_matrices(s.rotation, dR)
        assert ((s.angular_velocity - w).norm(dim=-1) / w.norm(dim=-1)).max() < 1e-6
    # the prop is rigid: its distance to the hand frame never changes
    with torch.no_grad():
        d = (bat.state(t).position - hand.state(t).position).norm(dim=-1)
    torch.testing.assert_close(d, torch.full_like(d, 0.4), atol=1e-12, rtol=0)


def test_body_parts_batch_over_time_shapes_and_one_pass(pitch):
    skel, clip, motion = pitch
    parts = [BodyPart.on(motion, "RightHand"), BodyPart.on(motion, "LeftFoot"), BodyPart.on(motion, 0)]
    t = torch.rand(4, 5, dtype=D) * 5
    with torch.no_grad():
        states = body_part_states(parts, t)
        assert states[0].position.shape == (4, 5, 3) and states[1].rotation.shape == (4, 5, 3, 3)
        single = parts[1].state(t[2, 3])
        torch.testing.assert_close(single.position, states[1].position[2, 3])
        frames = skel.forward_kinematics(motion(t))
        torch.testing.assert_close(states[2].position, frames.positions[..., 0, :])
    with pytest.raises(KeyError, match="no joint named"):
        BodyPart.on(motion, "Tail")
    with pytest.raises(ValueError, match="rotation must be"):
        BodyPart.on(motion, "Head", rotation=torch.zeros(2))


def test_jacrev_and_vmap_of_body_parts_over_times_and_parameters(pitch):
    skel, clip, motion = pitch
    hand = BodyPart.on(motion, "RightHand")
    t = torch.linspace(3.5, 3.8, 4, dtype=D)
    with torch.no_grad():
        torch.testing.assert_close(vmap(lambda x: hand.state(x).position)(t), hand.state(t).position)
    dpos_dt = vmap(jacrev(lambda x: hand.state(x).position))(t)
    with torch.no_grad():
        torch.testing.assert_close(dpos_dt, hand.state(t).velocity, atol=1e-10, rtol=0)
    control = motion.control.detach()

    def at(c):
        return torch.func.functional_call(motion, {"control": c}, (t,))

    J = jacrev(lambda c: skel.forward_kinematics(at(c)).positions[:, skel.joint_index("RightHand")])(control)
    eps = 1e-6
    k, col = 30, 5
    E = torch.zeros_like(control)
    E[k, col] = eps
    fd = (skel.forward_kinematics(at(control + E)).positions - skel.forward_kinematics(at(control - E)).positions)[
        :, skel.joint_index("RightHand")] / (2 * eps)
    torch.testing.assert_close(J[..., k, col], fd, atol=1e-8, rtol=0)


class TinyDecoder(torch.nn.Module):
    def __init__(self, n_dofs, activation=torch.nn.Tanh):
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(3, 16), activation(), torch.nn.Linear(16, n_dofs)).double()

    def forward(self, z, t):
        return self.net(torch.cat([z, t[..., None]], dim=-1))


def test_decoder_motion_is_a_motion_model(pitch):
    skel, clip, _ = pitch
    torch.manual_seed(0)
    model = DecoderMotion(skel, TinyDecoder(skel.n_dofs), torch.tensor([0.1, -0.2], dtype=D), time_range=(0, 1),
                          locked_pose=clip.dofs[0])
    assert [n for n, p in model.named_parameters() if p.requires_grad] == ["latent"]
    t = torch.linspace(0, 1, 6, dtype=D)
    h = model(t)
    torch.testing.assert_close(h[:, ~skel.editable], clip.dofs[0, ~skel.editable].expand(6, -1))
    torch.testing.assert_close(model.velocity(t), vmap(jacrev(model))(t))
    G = pullback_metric(model, t)
    J = jacrev(lambda z: torch.func.functional_call(model, {"latent": z}, (t,)))(model.latent.detach())
    J = J[:, skel.editable]  # (T, n_edit, L)
    torch.testing.assert_close(G, torch.einsum("tdp,tdq->pq", J, J))
    assert torch.linalg.eigvalsh(G).min() > 0
    with pytest.raises(ValueError, match="latent must be a vector"):
        DecoderMotion(skel, TinyDecoder(skel.n_dofs), torch.zeros(2, 2, dtype=D), time_range=(0, 1))


def test_a_decoder_evaluated_outside_its_time_range_warns(pitch):
    import warnings
    from torchhoi.motion import TimeRangeWarning
    skel, _, _ = pitch
    model = DecoderMotion(skel, TinyDecoder(skel.n_dofs), torch.tensor([0.1, -0.2], dtype=D), time_range=(0, 1))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model(torch.linspace(0.0, 1.0, 5, dtype=D))  # inside: quiet
        vmap(model)(torch.linspace(0.0, 1.5, 3, dtype=D))  # under vmap over times: not read, not raised
    with pytest.warns(TimeRangeWarning, match=r"t in \[0.5, 1.5\] s, outside its time_range \(0.0, 1.0\)"):
        model(torch.tensor([0.5, 1.5], dtype=D))


def _decoder_scene(skel, pose, activation):
    """A ball dropped onto the right hand of a decoder prior whose latent is the only control."""
    from sim_scenes import ball_dropped_on_hand
    torch.manual_seed(0)
    model = DecoderMotion(skel, TinyDecoder(skel.n_dofs, activation), torch.tensor([0.1, -0.2], dtype=D),
                          time_range=(0, 1.5), locked_pose=pose)
    # small motions around the captured pose: the decoder's output scaled down, added to it
    model.decoder.net[2].weight.data.mul_(0.02)
    model.decoder.net[2].bias.data.copy_(pose)
    return ball_dropped_on_hand(model)


@pytest.mark.parametrize("activation", [torch.nn.SiLU, torch.nn.Tanh])
def test_a_decoder_whose_ops_lack_forward_mode_rules_still_edits(pitch, activation):
    """nn.SiLU has no forward-mode rule for its derivative (silu_backward), which the closed-form
    path's Jacobian of the DOF rates needs (forward over forward): it falls back to reverse mode
    with a warning, and its rows are jacrev's through the replay."""
    from torchhoi.edit import BallTarget, Editor
    from torchhoi.sim.linear import linearize
    import warnings as _warnings
    skel, clip, _ = pitch
    scene = _decoder_scene(skel, clip.dofs[0], activation)
    editor = Editor(scene, 1.2)
    traj = editor.trajectory()
    assert [e.kind for e in traj.detected][:1] == ["collider"]
    x = traj.state("ball", torch.tensor(1.0, dtype=D)).position.detach()
    drag = BallTarget("drag", ball="ball", time=1.0, target=(x + torch.tensor([0.01, 0.0, 0.0], dtype=D)).tolist())
    with _warnings.catch_warnings(record=True) as caught:
        _warnings.simplefilter("always")
        _, fast = linearize(scene, traj.detected, 1.2, [drag])
    reverse = [w for w in caught if "reverse mode" in str(w.message)]
    assert len(reverse) == (1 if activation is torch.nn.SiLU else 0)
    from torchhoi._functional import call_with
    from torchhoi.sim import replay

    def residual(u):  # the oracle: jacrev through the differentiable replay of the same story
        return call_with(scene, scene.unflatten(u), lambda: drag.residual(replay(scene, traj.detected, 1.2), scene))

    u = scene.flatten()
    J, C = jacrev(residual)(u), residual(u).detach()
    torch.testing.assert_close(fast[0][1].reshape(J.shape), J, atol=1e-9 * float(J.abs().max()), rtol=0)
    torch.testing.assert_close(fast[0][0], C, atol=1e-12, rtol=0)
    # the jacrev path's rows (its kinematics the jets' first-order expansion: motion.linearized)
    slow = Editor(scene, 1.2, fast=False)
    slow.add(BallTarget("drag", ball="ball", time=1.0, target=drag.target))
    with _warnings.catch_warnings():
        _warnings.simplefilter("ignore")
        rows = slow.rows()
    assert not rows.closed_form
    torch.testing.assert_close(rows.J, J, atol=1e-9 * float(J.abs().max()), rtol=0)
    with _warnings.catch_warnings():
        _warnings.simplefilter("ignore")
        editor.add(BallTarget("drag", ball="ball", time=1.0, target=x.tolist()))
        report = editor.step({"drag": drag.target})
    assert report.accepted


def test_learned_prior_example_runs():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "learned_prior.py"
    spec = importlib.util.spec_from_file_location("learned_prior", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    results = module.main(["--steps", "150", "--latent", "4"])
    assert results["fit_rms_mm"] < 80  # a tiny decoder after 150 steps: a rough walk, not noise
    assert results["pullback"]["miss_m"] < 0.02


def skating_walk():
    skel, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT,
                                   drop_first_frame=True)
    dofs = clip.dofs.clone()
    dofs[:, skel.dof_index("Hips", "Xposition")] += 0.03 * torch.sin(2 * math.pi * clip.times / 0.6)
    return skel, clip, SplineMotion.fit(skel, torchhoi.Clip(dofs, clip.frame_time))


def test_foot_skating_measure_on_closed_form_tracks():
    t = torch.arange(100, dtype=D) / 100
    planted = torch.stack([torch.zeros_like(t), 0.05 + torch.zeros_like(t), torch.zeros_like(t)], -1)
    sliding = planted + torch.stack([0.5 * t, 0 * t, 0 * t], -1)  # 0.5 m/s along x on the floor
    lifted = planted + torch.stack([0 * t, 0.5 * (t > 0.5), 0 * t], -1)  # leaves the floor halfway
    r = measure_foot_skating(torch.stack([planted, sliding, lifted], 1), 0.01)
    assert r.contact[:, :2].all() and r.contact[:50, 2].all() and not r.contact[51:, 2].any()
    torch.testing.assert_close(r.mean_contact_speed[:2], torch.tensor([0.0, 0.5], dtype=D))
    torch.testing.assert_close(r.slide_distance[1], torch.tensor(0.5, dtype=D))


def test_remove_foot_skating_pins_planted_feet_and_keeps_the_body():
    skel, clip, motion = skating_walk()
    parts = foot_parts(motion)
    assert [p.name for p in parts] == ["LeftFoot", "RightFoot", "LeftToeBase_end", "RightToeBase_end"]
    before_control = motion.control.detach().clone()
    out = remove_foot_skating(motion, clip.times)
    assert torch.equal(motion.control.detach(), before_control)  # the input is untouched
    assert (out.after.slide_distance < 0.1 * out.before.slide_distance).all()
    assert out.residuals[-1] < 0.01 and out.residuals[-1] < out.residuals[0]
    with torch.no_grad():
        head = skel.joint_index("Head")
        moved = (out.motion.kinematics(clip.times, False).positions[:, head] -
                 motion.kinematics(clip.times, False).positions[:, head]).norm(dim=-1)
    assert moved.max() < 1e-12  # legs_only: the root and upper body keep their path
