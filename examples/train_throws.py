"""Train through the simulator: learn release times and arm motions so a batch of throws land on
their targets, with torch.optim, the way an ML training loop would call torchhoi.

    python examples/train_throws.py [--steps 60] [--throws 4]

Each throw is its own Scene: an arm (a shoulder hinge on a stand) swings forward with a spline
motion and holds a ball until ``release_time``; the ball then flies and lands on the ground. The
loss is the squared distance between each ball's first landing point and its target; its
gradient flows through the detected story (release, flight, landing) by the implicit-function
steps of torchhoi.sim, into every scene's release time and spline control points. Each step goes
through ``story_safe_step`` in report mode: it says how many throws' stories (release, landing
and the bounces after it) the optimiser's step changed.
"""
from __future__ import annotations

import argparse

import torch

import torchhoi
from torchhoi.motion import BodyPart, SplineMotion
from torchhoi.sim import Ball, Grasp, Plane, Scene, SphereCollider, story_safe_step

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


def landing_x(scene: Scene) -> torch.Tensor:
    traj = scene(2.5)
    landing = next(e for e in traj.events if e.kind == "plane")
    return landing.after[0][0]  # differentiable in every parameter through the event chain


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--throws", type=int, default=4)
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    scenes = [make_throw(0.45 + 0.02 * k) for k in range(args.throws)]
    targets = torch.linspace(1.5, 2.5, args.throws, dtype=D)
    params = [p for s in scenes for p in s.parameters() if p.requires_grad]
    optimiser = torch.optim.Adam(params, lr=0.02)
    history = []
    changed = 0
    for step in range(args.steps):
        optimiser.zero_grad()
        landed = torch.stack([landing_x(s) for s in scenes])
        loss = ((landed - targets) ** 2).mean()
        loss.backward()
        # optimiser.step(), checking each throw's contact story (release, landing, bounces): a
        # changed story means the next gradient is of another story (on_change="halve" would keep it)
        worlds = story_safe_step(optimiser, scenes, 2.5, on_change="report")
        changed += sum(not w.story_kept for w in worlds)
        history.append(float(loss.detach()))
        if step % 10 == 0 or step == args.steps - 1:
            print(f"step {step:3d}  loss {history[-1]:.3e} m^2  landing {[round(float(x), 3) for x in landed.detach()]}"
                  f"  stories changed so far {changed}")
    releases = [float(s.grasps["throw"].release_time.detach()) for s in scenes]
    print(f"targets {targets.tolist()}, learnt release times {[round(r, 3) for r in releases]}")
    return {"loss": history, "release_times": releases, "stories_changed": changed}


if __name__ == "__main__":
    main()
