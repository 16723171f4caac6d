"""What the slot-attention keys of a SLATE encoder carry: pixel position or object identity.

    python -m experiments.slot_key_sources [--run-dirs D ...] [--random-init]
        [--frames 256] [--data-root data/slate] [--out results.json]

Slot attention assigns each pixel to the slot whose query best matches the pixel's key, so
slots can separate objects only as far as the keys do. For each encoder (default: the task's
committed paper-size checkpoint) and the first ``--frames`` of its held-out frames, this
computes the per-pixel features of every stage from the CNN to the keys and values, at the
encoder's resolution, takes the ground-truth object ids to that resolution by nearest
neighbour, and reports:

- ``variance_explained``: the fraction of the keys' variance (summed over channels) that the
  mean key of each pixel position explains, and the fraction the mean key of each object id
  explains, over foreground pixels and over every pixel (:func:`variance_explained`); the same
  for every stage between the CNN and the keys (:data:`STAGES`: the CNN output with its
  position embedding, the LayerNorm after it, the MLP after that, slot attention's own input
  LayerNorm) and for the values, to say where along the way each share changes;
- ``cosine_by_distance``: within a frame, the mean cosine similarity of the keys of two
  foreground pixels of the same object and of two different objects, for pixel pairs at
  distances 1-4, 4-8 and 8-16 (random pairs, fixed seed): how much more alike a key is to
  its own object's keys than to a neighbour's at the same distance;
- ``fg_ari_keys_without_position``: a test-time intervention. Slot attention is run again
  on the same frames with the same initial slots, but every key has its position's mean key
  (over these frames) replaced by the mean over positions, so that the keys differ only in
  what is not a function of the pixel's place; reported are the held-out FG-ARI, object
  purity and objects sharing a slot as trained and so changed (:func:`keys_offset_fg_ari`).
  Nothing is retrained: it says how much of the binding the trained slot attention does
  rests on the positional part of the keys, not how to train without it. Both arms are
  scored by the same function, so the as-trained arm encodes the frames once more.

For an encoder whose keys are computed without the position embedding (``slot_keys=
"content"``), the stages above are the values' stream, and the keys' own stream is reported
too (:data:`CONTENT_STAGES`: the CNN's output before the embedding, the MLP's and slot
attention's LayerNorm on it).

``--random-init`` adds, for each encoder, the same numbers for freshly initialised
parameters of its config (seed 1): what training changed.
"""

from __future__ import annotations

import datetime
import sys

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from experiments.common import (
    masks_at_resolution,
    slate_run_parser,
    slate_runs_with_masks,
    write_result,
)
from roca_jax.fg_ari import fg_ari, object_binding
from roca_jax.slate import Slate, attention_labels, init_params, make_model, preprocess

#: distance bands (in pixels of the encoder's grid) of ``cosine_by_distance``
BANDS = ((1, 4), (4, 8), (8, 16))
#: the per-pixel features from the CNN to slot attention, in order: (name, module path under
#: the encoder's captured intermediates)
STAGES = (("cnn_with_position", ("cnn",)), ("input_norm", ("input_norm",)),
          ("input_mlp", ("input_mlp_out",)),
          ("slot_attention_norm", ("slot_attention", "norm_inputs")),
          ("keys", ("slot_attention", "project_k")),
          ("values", ("slot_attention", "project_v")))
#: the stages an encoder with ``slot_keys="content"`` adds: the keys' own stream, without the
#: position embedding (name, module path, which call of the module, which element of a
#: tuple output); the stages above are then the values' stream
CONTENT_STAGES = (("cnn_content", ("cnn",), 0, 1), ("input_mlp_content", ("input_mlp_out",), 1, 0),
                  ("slot_attention_norm_keys", ("slot_attention", "norm_inputs"), 1, 0))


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


def stages_of(config) -> list:
    """``(name, module path, call, tuple element)`` of every stage reported for ``config``:
    :data:`STAGES` (first call, first element), and :data:`CONTENT_STAGES` too when its keys
    are computed without the position embedding."""
    stages = [(name, path, 0, 0) for name, path in STAGES]
    return stages + list(CONTENT_STAGES) if config.slot_keys == "content" else stages


def key_sources(config, params, frames: np.ndarray, masks: np.ndarray,
                batch: int = 64) -> dict:
    """The three reports of the module docstring for one encoder's ``params``."""
    model, r = make_model(config), config.resolution

    @jax.jit
    def features(params, frames):
        _, state = model.apply(params, preprocess(frames, r), None, method=Slate.encode,
                               rngs={"slots": jax.random.key(0)},
                               capture_intermediates=True, mutable=["intermediates"])
        inter = state["intermediates"]["encoder"]
        out = {}
        for name, path, call, element in stages_of(config):
            node = inter
            for part in path:
                node = node[part]
            value = node["__call__"][call]
            value = value[element] if isinstance(value, tuple) else value
            out[name] = value.reshape(frames.shape[0], r * r, -1)
        return out

    parts = [jax.tree.map(lambda a: np.asarray(a, np.float32),
                          features(params, frames[i:i + batch]))
             for i in range(0, len(frames), batch)]
    stages = {name: np.concatenate([p[name] for p in parts]) for name, *_ in stages_of(config)}
    keys, n = stages["keys"], len(frames)
    ids = masks_at_resolution(masks, r).reshape(n, r * r).astype(np.int64)
    position = np.broadcast_to(np.arange(r * r), (n, r * r)).reshape(-1)
    flat_ids = ids.reshape(-1)
    shares = {}
    for name, values in stages.items():
        values = values.reshape(n * r * r, -1)
        shares[name] = {
            where: {"position": round(variance_explained(values[sel], position[sel]), 4),
                    "object_id": round(variance_explained(values[sel], flat_ids[sel]), 4)}
            for where, sel in (("foreground", flat_ids > 0),
                               ("every_pixel", np.ones_like(flat_ids, bool)))}
    mean_by_position = keys.mean(0)  # [R * R, D]
    offset = mean_by_position.mean(0, keepdims=True) - mean_by_position
    return {"variance_explained": shares,
            "cosine_by_distance": cosine_by_distance(keys, ids, r),
            "fg_ari_keys_without_position": {
                "as_trained": keys_offset_fg_ari(config, params, frames, masks, None, batch),
                "keys_without_position": keys_offset_fg_ari(config, params, frames, masks,
                                                             offset, batch)}}


def keys_offset_fg_ari(config, params, frames: np.ndarray, masks: np.ndarray,
                       offset: np.ndarray | None, batch: int = 64) -> dict:
    """Held-out FG-ARI, object purity and objects sharing a slot of ``frames`` (uint8
    ``[N, H, W, 3]``, ids ``masks [N, H, W]``) with ``offset [R * R, D]`` added to every
    image's slot-attention keys (None: as trained). The same initial slots for every call
    (key 0), so that two calls differ only by the offset."""
    model, r, k = make_model(config), config.resolution, config.num_slots
    num_ids = int(np.max(masks)) + 1

    def shift_keys(next_fun, args, kwargs, context):
        out = next_fun(*args, **kwargs)
        if (offset is not None and context.module.name == "project_k"
                and context.method_name == "__call__"):
            out = out + jnp.asarray(offset, out.dtype)
        return out

    @jax.jit
    def scores(params, frames, masks):
        with nn.intercept_methods(shift_keys):
            _, attention = model.apply(params, preprocess(frames, r), None,
                                       method=Slate.encode, rngs={"slots": jax.random.key(0)})
        labels = attention_labels(attention.reshape(-1, k, r, r), *masks.shape[1:])
        purity, shared, objects = object_binding(labels, masks, k, num_ids)
        return fg_ari(labels, masks, k, num_ids), purity, shared, objects

    parts = [[np.asarray(v) for v in scores(params, frames[i:i + batch],
                                            np.asarray(masks[i:i + batch], np.int32))]
             for i in range(0, len(frames), batch)]
    ari, purity, shared, objects = (np.concatenate([p[j] for p in parts]) for j in range(4))
    return {"fg_ari": round(float(ari.mean()), 4),
            "object_purity": round(float(purity.sum() / objects.sum()), 4),
            "objects_sharing_a_slot": round(float(shared.sum() / objects.sum()), 4)}


def main(argv=None) -> dict:
    parser, parse = slate_run_parser(__doc__.splitlines()[0], min_frames=2)
    parser.add_argument("--random-init", action="store_true",
                        help="also each config with freshly initialised parameters")
    args = parse(argv)
    rows = []
    for run_dir, config, params, frames, masks in slate_runs_with_masks(parser, args):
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
            fa = row["fg_ari_keys_without_position"]
            print(f"    FG-ARI {fa['as_trained']['fg_ari']:.4f} as trained, "
                  f"{fa['keys_without_position']['fg_ari']:.4f} with the keys' positional "
                  "mean removed", flush=True)
    argv = sys.argv[1:] if argv is None else argv
    return write_result({"command": " ".join(["python -m experiments.slot_key_sources", *argv]),
                         "device": jax.devices()[0].device_kind,
                         "date": datetime.date.today().isoformat(), "rows": rows}, args.out)


if __name__ == "__main__":
    main()
