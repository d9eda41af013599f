"""Train through the simulator: learn release times and arm motions so a batch of throws land on
their targets, with torch.optim, the way an ML training loop would call torchhoi.

    python examples/train_throws.py [--steps 60] [--throws 4]

One Scene, many worlds: an arm (a shoulder hinge on a stand) swings forward with a spline motion
and holds a ball until ``release_time``; the ball then flies and lands on the ground. Each throw
is a world of :func:`torchhoi.sim.simulate_batch` with its own release time and spline control
points (tensors with a leading dimension of throws, the optimiser's parameters); every world is
simulated on its own detected story, all at once. The loss is the squared distance between each
ball's first landing point and its target; its gradient flows through each world's story
(release, flight, landing) by the implicit-function steps of torchhoi.sim. Each step reports how
many throws' stories (release, landing and the bounces after it) the optimiser's last step
changed: a changed story means the next gradient is of another story.
"""
from __future__ import annotations

import argparse

import torch

import torchhoi
from torchhoi.motion import BodyPart, SplineMotion
from torchhoi.sim import Ball, Grasp, Plane, Scene, SphereCollider, simulate_batch

D = torch.float64


def make_throw(release_time: float) -> Scene:
    skeleton = torchhoi.Skeleton(["stand", "shoulder"], [-1, 0], torch.tensor([[0.0, 1.4, 0.0], [0.0, 0.0, 0.0]]),
                                 [(), ("Zrotation",)], end_site_parents=[1],
                                 end_site_offsets=torch.tensor([[0.0, -0.6, 0.0]]))
    t = torch.arange(0, 121, dtype=D) / 120
    swing = torch.clamp(t / 0.8, max=1.0)
    arm = SplineMotion.fit(skeleton, torchhoi.Clip((2.6 * swing * swing)[:, None] - 0.2, 1 / 120))  # an underarm swing
    scene = Scene()
    scene.add_character("arm", arm)
    hand = BodyPart.on(arm, "shoulder", [0.0, -0.6, 0.0])
    scene.add_collider("hand", SphereCollider(hand, 0.03))
    scene.add_ball("ball", Ball([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], radius=0.035))
    scene.add_grasp("throw", Grasp("ball", "hand", release_time=release_time))
    scene.exclude_pair("ball", "hand")
    scene.add_plane("ground", Plane())
    for group in ("balls.ball.state", "balls.ball.restitution", "planes.ground.geometry", "planes.ground.restitution",
                  "colliders.hand.restitution"):
        scene.freeze(group)
    return scene


def first_landing_x(trajectory) -> torch.Tensor:
    """Where the ball first lands (x, m): differentiable in every parameter through the event chain."""
    landing = next(e for e in trajectory.events if e.kind == "plane")
    return landing.after.position[0]


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--throws", type=int, default=4)
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    scene = make_throw(0.45)
    B = args.throws
    # the worlds' parameters: one row per throw (the scene's own values are the starting point)
    release = (0.45 + 0.02 * torch.arange(B, dtype=D)).requires_grad_()
    control = scene.characters["arm"].control.detach().expand(B, -1, -1).clone().requires_grad_()
    targets = torch.linspace(1.5, 2.5, B, dtype=D)
    optimiser = torch.optim.Adam([release, control], lr=0.02)
    history, changed, before = [], 0, None
    for step in range(args.steps):
        optimiser.zero_grad()
        batch = simulate_batch(scene, {"grasps.throw.release_time": release, "characters.arm.control": control},
                               first_landing_x, 2.5)
        stories = [batch.stories[int(k)].story for k in batch.story_of]  # each throw's own (per ball) story
        if before is not None:  # what the last optimiser step did to each throw's story
            changed += sum(a != b for a, b in zip(before, stories))
        before = stories
        loss = ((batch.values - targets) ** 2).mean()
        loss.backward()
        optimiser.step()
        history.append(float(loss.detach()))
        if step % 10 == 0 or step == args.steps - 1:
            print(f"step {step:3d}  loss {history[-1]:.3e} m^2  landing {[round(float(x), 3) for x in batch.values.detach()]}"
                  f"  stories changed so far {changed}  ({batch.distinct_stories} distinct now)")
    releases = [round(float(r), 4) for r in release.detach()]
    print(f"targets {targets.tolist()}, learnt release times {[round(r, 3) for r in releases]}")
    return {"loss": history, "release_times": releases, "stories_changed": changed}


if __name__ == "__main__":
    main()
