"""An independent, deliberately naive numpy painter for Shapes2D, used only by tests.

It paints each active object's 11x11 mask at its cell's top-left pixel in index order, clipped
at the border -- the original renderer's procedure -- so that the jitted cell-tile renderer in
`envs.shapes2d` can be checked against it pixel for pixel.
"""

import numpy as np

from envs.shapes2d import CELL, MASKS


def paint_ids(positions, active, shapes, width):
    size = CELL * width
    ids = np.zeros((size, size), np.int32)
    for i, ((row, col), on, shape) in enumerate(zip(positions, active, shapes, strict=True)):
        if not on:
            continue
        mask = MASKS[shape]
        y0, x0 = CELL * row, CELL * col
        h, w = min(mask.shape[0], size - y0), min(mask.shape[1], size - x0)
        region = ids[y0 : y0 + h, x0 : x0 + w]
        region[mask[:h, :w]] = i + 1
    return ids


def paint_rgb(positions, active, shapes, colors, width):
    palette = np.concatenate([np.zeros((1, 3), np.uint8), np.asarray(colors, np.uint8)])
    return palette[paint_ids(positions, active, shapes, width)]
