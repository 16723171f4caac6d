"""Do a SLATE's slots split the frame into bands? The objects that share a slot, by how far
apart they lie along each axis.

    python -m experiments.slot_layout --run-dirs D [D ...] [--frames 500]
        [--data-root data/slate] [--out results.json]

On each run's held-out frames, an object's slot is the slot that holds most of its pixels
(:func:`roca_jax.fg_ari.majority_slots` over the attention argmax) and its centre the mean
of its pixels' coordinates. Over every pair of objects in a frame: the share of pairs that
share a slot and, among those pairs, the mean distance of their centres along the rows
(``dy``) and along the columns (``dx``), in pixels, against the same over all pairs.

Slots that take a region around each object (a Voronoi-like split) merge near neighbours in
any direction: both distances fall alike below the all-pairs values. Slots that take
horizontal bands merge the objects of a band whatever their columns: ``dy`` falls and ``dx``
stays near its all-pairs value (``dx_over_dy`` of the sharing pairs well above that of all
pairs).
"""

from __future__ import annotations

import argparse
import os

import jax
import jax.numpy as jnp
import numpy as np

from experiments.common import write_result
from roca_jax.fg_ari import majority_slots, object_pairs
from roca_jax.pretrain import load_params, load_val_frames
from roca_jax.slate import attention_labels, encode_jit


def centres(ids: np.ndarray, num_ids: int) -> np.ndarray:
    """``ids`` int ``[B, H, W]`` -> ``[B, num_ids, 2]``: each id's mean (row, column) over its
    pixels (NaN for an id absent from the image)."""
    b, h, w = ids.shape
    rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    onehot = ids[..., None] == np.arange(num_ids)  # [B, H, W, n]
    count = onehot.sum(axis=(1, 2)).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        cy = np.einsum("bhwn,hw->bn", onehot, rows) / count
        cx = np.einsum("bhwn,hw->bn", onehot, cols) / count
    return np.stack([cy, cx], axis=-1)


def pair_layout(slot: np.ndarray, present: np.ndarray, centre: np.ndarray) -> dict:
    """``slot`` int ``[B, n]``, ``present`` bool ``[B, n]``, ``centre`` ``[B, n, 2]`` (row,
    column) -> the pair statistics of the module docstring."""
    i, j, both, same = object_pairs(slot, present)
    dy = np.abs(centre[:, i, 0] - centre[:, j, 0])
    dx = np.abs(centre[:, i, 1] - centre[:, j, 1])

    def means(mask):
        if not mask.any():
            return {"dy": None, "dx": None, "dx_over_dy": None}
        my, mx = float(dy[mask].mean()), float(dx[mask].mean())
        return {"dy": my, "dx": mx, "dx_over_dy": mx / my if my > 0 else None}

    return {"pairs": int(both.sum()), "sharing": int(same.sum()),
            "share_of_pairs_sharing_a_slot": float(same.sum() / max(int(both.sum()), 1)),
            "all_pairs": means(both), "pairs_sharing_a_slot": means(same)}


def layout_of_run(run_dir: str, frames: int, data_root: str, batch: int = 100) -> dict:
    config, params = load_params(run_dir)
    data = load_val_frames(config, data_root, verbose=False)
    if data.masks is None:
        raise ValueError(f"the held-out frames of {run_dir} carry no object masks")
    count = min(frames, len(data))
    slots, presents, cents = [], [], []
    num_ids = int(np.asarray(data.masks[:count]).max()) + 1
    for start in range(0, count, batch):
        stop = min(start + batch, count)
        images = np.asarray(data.frames[start:stop])
        ids = np.asarray(data.masks[start:stop]).astype(np.int32)
        _, maps = encode_jit(params, images, jax.random.key(start), config=config,
                             return_attention=True)
        labels = attention_labels(maps, *ids.shape[1:3])
        slot, present = majority_slots(labels, jnp.asarray(ids), config.num_slots, num_ids)
        slots.append(np.asarray(slot))
        presents.append(np.asarray(present))
        cents.append(centres(ids, num_ids))
    result = pair_layout(np.concatenate(slots), np.concatenate(presents),
                         np.concatenate(cents))
    return {"run_dir": run_dir, "frames": count, "num_slots": config.num_slots, **result}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dirs", nargs="+", required=True)
    parser.add_argument("--frames", type=int, default=500)
    parser.add_argument("--data-root", default=os.path.join("data", "slate"))
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    if args.frames < 1:
        parser.error(f"--frames={args.frames} must be at least 1")
    runs = []
    for run_dir in args.run_dirs:
        r = layout_of_run(run_dir, args.frames, args.data_root)
        runs.append(r)
        a, s = r["all_pairs"], r["pairs_sharing_a_slot"]
        fmt = (lambda v: "-" if v is None else f"{v:.2f}")
        print(f"{run_dir}: {r['frames']} frames, {r['pairs']} object pairs, "
              f"{r['share_of_pairs_sharing_a_slot']:.3f} share a slot; mean distance dy / dx "
              f"(px): all pairs {fmt(a['dy'])} / {fmt(a['dx'])} (dx/dy {fmt(a['dx_over_dy'])}), "
              f"sharing a slot {fmt(s['dy'])} / {fmt(s['dx'])} (dx/dy {fmt(s['dx_over_dy'])})")
    result = {"frames": args.frames, "device": jax.devices()[0].device_kind,
              "jax": jax.__version__, "runs": runs}
    return write_result(result, args.out)


if __name__ == "__main__":
    main()
