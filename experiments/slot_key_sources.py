"""What the slot-attention keys of a SLATE encoder carry: pixel position or object identity.

    python -m experiments.slot_key_sources [--run-dirs D ...] [--random-init]
        [--frames 256] [--data-root data/slate] [--out results.json]

Slot attention assigns each pixel to the slot whose query best matches the pixel's key, so
slots can separate objects only as far as the keys do. For each encoder (default: the task's
committed paper-size checkpoint) and the first ``--frames`` of its held-out frames, this
computes the keys (``slot_attention/project_k`` of the encoder's inputs) and the CNN output
with its position embedding added, at the encoder's resolution, the ground-truth object ids
taken to that resolution by nearest neighbour, and reports:

- ``variance_explained``: the fraction of the keys' variance (summed over channels) that the
  mean key of each pixel position explains, and the fraction the mean key of each object id
  explains, over foreground pixels and over every pixel (:func:`variance_explained`);
- ``cosine_by_distance``: within a frame, the mean cosine similarity of the keys of two
  foreground pixels of the same object and of two different objects, for pixel pairs at
  distances 1-4, 4-8 and 8-16 (random pairs, fixed seed): how much more alike a key is to
  its own object's keys than to a neighbour's at the same distance.

``--random-init`` adds, for each encoder, the same numbers for freshly initialised
parameters of its config (seed 1): what training changed.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import sys

import jax
import numpy as np

from experiments.common import write_result
from roca_jax.pretrain import find_checkpoint, load_params, load_val_frames
from roca_jax.slate import Slate, init_params, make_model, preprocess

#: distance bands (in pixels of the encoder's grid) of ``cosine_by_distance``
BANDS = ((1, 4), (4, 8), (8, 16))


def variance_explained(values: np.ndarray, groups: np.ndarray) -> float:
    """``1 - SS_within / SS_total`` of ``values [M, D]`` grouped by the integer labels
    ``groups [M]``: the share of the total squared deviation from the overall mean (summed
    over the D channels) that the per-group means account for. 1.0 when every group is
    constant, 0.0 when every group has the overall mean."""
    values = np.asarray(values, np.float64)
    groups = np.asarray(groups)
    if values.ndim != 2 or groups.shape != values.shape[:1]:
        raise ValueError(f"values {values.shape} and groups {groups.shape}: expected [M, D] "
                         "and [M]")
    total = float(np.sum((values - values.mean(0)) ** 2))
    if total == 0.0:
        raise ValueError("values do not vary: the share of their variance is undefined")
    labels, index = np.unique(groups, return_inverse=True)
    sums = np.zeros((len(labels), values.shape[1]))
    np.add.at(sums, index, values)
    means = sums / np.bincount(index)[:, None]
    return 1.0 - float(np.sum((values - means[index]) ** 2)) / total


def cosine_by_distance(keys: np.ndarray, ids: np.ndarray, resolution: int, pairs: int = 4000,
                       seed: int = 0) -> dict:
    """``keys [N, R * R, D]``, ``ids [N, R * R]`` (0 = background): for each band of
    :data:`BANDS`, the mean cosine similarity of random foreground pixel pairs of one frame
    that lie on the same object and on different objects, with the number of pairs of each."""
    unit = keys / np.maximum(np.linalg.norm(keys, axis=-1, keepdims=True), 1e-12)
    rows, cols = np.divmod(np.arange(resolution * resolution), resolution)
    rng = np.random.default_rng(seed)
    sums = {band: {"same": [0.0, 0], "other": [0.0, 0]} for band in BANDS}
    for frame in range(len(keys)):
        fg = np.flatnonzero(ids[frame] > 0)
        if len(fg) < 2:
            continue
        a, b = rng.choice(fg, pairs), rng.choice(fg, pairs)
        dist = np.hypot(rows[a] - rows[b], cols[a] - cols[b])
        cos = np.sum(unit[frame, a] * unit[frame, b], axis=-1)
        same = ids[frame, a] == ids[frame, b]
        for lo, hi in BANDS:
            near = (dist >= lo) & (dist < hi)
            for name, sel in (("same", near & same), ("other", near & ~same)):
                sums[(lo, hi)][name][0] += float(cos[sel].sum())
                sums[(lo, hi)][name][1] += int(sel.sum())
    return {f"{lo}-{hi}": {f"{name}_object": (round(s / n, 4) if n else None)
                           for name, (s, n) in d.items()}
            | {f"{name}_pairs": n for name, (_, n) in d.items()}
            for (lo, hi), d in sums.items()}


def key_sources(config, params, frames: np.ndarray, masks: np.ndarray,
                batch: int = 64) -> dict:
    """The two reports of the module docstring for one encoder's ``params``."""
    model, r = make_model(config), config.resolution

    @jax.jit
    def features(params, frames):
        _, state = model.apply(params, preprocess(frames, r), None, method=Slate.encode,
                               rngs={"slots": jax.random.key(0)},
                               capture_intermediates=True, mutable=["intermediates"])
        inter = state["intermediates"]["encoder"]
        return (inter["slot_attention"]["project_k"]["__call__"][0],
                inter["cnn"]["__call__"][0])

    keys, cnn = [], []
    for i in range(0, len(frames), batch):
        k, x = features(params, frames[i:i + batch])
        keys.append(np.asarray(k, np.float32))
        cnn.append(np.asarray(x, np.float32).reshape(len(k), r * r, -1))
    keys, cnn = np.concatenate(keys), np.concatenate(cnn)
    n = len(frames)
    src = (np.arange(r) * masks.shape[1]) // r  # nearest neighbour, mask -> R x R
    ids = np.asarray(masks)[:, src][:, :, src].reshape(n, r * r).astype(np.int64)
    position = np.broadcast_to(np.arange(r * r), (n, r * r)).reshape(-1)
    flat_ids = ids.reshape(-1)
    shares = {}
    for name, values in (("keys", keys), ("cnn_with_position", cnn)):
        values = values.reshape(n * r * r, -1)
        shares[name] = {
            where: {"position": round(variance_explained(values[sel], position[sel]), 4),
                    "object_id": round(variance_explained(values[sel], flat_ids[sel]), 4)}
            for where, sel in (("foreground", flat_ids > 0),
                               ("every_pixel", np.ones_like(flat_ids, bool)))}
    return {"variance_explained": shares,
            "cosine_by_distance": cosine_by_distance(keys, ids, r)}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dirs", nargs="+", default=None,
                        help="SLATE run folders (default: the Navigation5x5 paper checkpoint)")
    parser.add_argument("--random-init", action="store_true",
                        help="also each config with freshly initialised parameters")
    parser.add_argument("--frames", type=int, default=256,
                        help="held-out frames (a set of this size, collected when absent)")
    parser.add_argument("--data-root", default=os.path.join("data", "slate"))
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    if args.frames < 2:
        parser.error(f"--frames={args.frames} must be at least 2")
    rows = []
    for run_dir in args.run_dirs or [find_checkpoint("navigation5x5", "paper")]:
        config, params = load_params(run_dir)
        config = dataclasses.replace(config, val_frames=args.frames)
        data = load_val_frames(config, args.data_root)
        if data.masks is None:
            parser.error(f"{run_dir}: the held-out frames of {config.task} have no "
                         "object-id masks")
        frames, masks = np.asarray(data.frames), np.asarray(data.masks)
        variants = [("trained", params)]
        if args.random_init:
            variants.append(("random_init", init_params(config, jax.random.key(1))))
        for label, p in variants:
            row = {"run_dir": run_dir, "parameters": label, "task": config.task,
                   "resolution": config.resolution, "frames": len(frames),
                   **key_sources(config, p, frames, masks)}
            rows.append(row)
            fg = row["variance_explained"]["keys"]["foreground"]
            near = row["cosine_by_distance"]["1-4"]
            print(f"{run_dir} ({label}): keys on foreground pixels: position explains "
                  f"{fg['position']:.3f} of their variance, object id {fg['object_id']:.3f}; "
                  f"cosine at 1-4 px, same object {near['same_object']}, other object "
                  f"{near['other_object']}", flush=True)
    argv = sys.argv[1:] if argv is None else argv
    return write_result({"command": " ".join(["python -m experiments.slot_key_sources", *argv]),
                         "device": jax.devices()[0].device_kind,
                         "date": datetime.date.today().isoformat(), "rows": rows}, args.out)


if __name__ == "__main__":
    main()
