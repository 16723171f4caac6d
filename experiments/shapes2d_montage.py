"""Montage of the start states of all five paper Shapes2D tasks (4 seeds each), as a PNG.

    python -m experiments.shapes2d_montage [--out experiments/results/shapes2d_start_states.png]

Rows are tasks, columns seeds; each frame is the environment's own uint8 render, scaled up
with nearest-neighbour so single pixels stay visible.
"""

from __future__ import annotations

import argparse

import jax
import numpy as np
from PIL import Image, ImageDraw

import envs

TASKS = [
    "Navigation5x5",
    "PushingNoAgent5x5",
    "Navigation10x10",
    "Navigation5x5MultiShape",
    "Navigation5x5MultiColor",
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="experiments/results/shapes2d_start_states.png")
    parser.add_argument("--seeds", type=int, default=4)
    args = parser.parse_args()

    tile, label_w, gap = 200, 190, 6
    rows = []
    for task in TASKS:
        env, params = envs.make(task)
        keys = jax.random.split(jax.random.key(0), args.seeds)
        obs, _ = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
        rows.append((task, np.asarray(obs)))

    width = label_w + args.seeds * (tile + gap)
    height = len(rows) * (tile + gap) + gap
    canvas = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    for r, (task, frames) in enumerate(rows):
        y = gap + r * (tile + gap)
        draw.text((8, y + tile // 2 - 6), task, fill=(0, 0, 0))
        for c, frame in enumerate(frames):
            img = Image.fromarray(frame).resize((tile, tile), Image.NEAREST)
            canvas.paste(img, (label_w + c * (tile + gap), y))
    canvas.save(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
