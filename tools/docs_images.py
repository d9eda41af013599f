"""Pick one frame per scene from a demo run's ``after.gif`` into ``docs/_static/scenes/<scene>.png``.

Usage: ``python -m torchhoi demo --out out && python tools/docs_images.py out``.
"""
import argparse
from pathlib import Path

import imageio.v3 as iio

FRACTION = {"juggling": 0.85, "soccer": 0.55, "baseball": 0.8, "kick": 0.6, "passing": 0.5, "paddles": 0.5}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("demo_out", type=Path)
    parser.add_argument("--to", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "_static" / "scenes")
    args = parser.parse_args()
    args.to.mkdir(parents=True, exist_ok=True)
    for gif in sorted(args.demo_out.glob("*/after.gif")):
        frames = iio.imread(gif)
        frame = frames[int(FRACTION.get(gif.parent.name, 0.5) * (len(frames) - 1))][..., :3]
        iio.imwrite(args.to / f"{gif.parent.name}.png", frame)
        print(args.to / f"{gif.parent.name}.png")


if __name__ == "__main__":
    main()
