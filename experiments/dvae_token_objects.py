"""What the dVAE's tokens say about the objects: how many of the vocabulary a SLATE uses, and
how much of an object's identity a patch's token carries.

    python -m experiments.dvae_token_objects [--run-dirs D ...] [--frames 256]
        [--data-root data/slate] [--out results.json]

SLATE's transformer decoder is trained to predict the dVAE's tokens of a frame from the
slots, so the tokens are all the decoder asks the slots for: if two objects give the same
tokens, nothing in the loss needs them apart. For each encoder (default: the task's committed
paper-size checkpoint) and the first ``--frames`` of its held-out frames, the ground-truth
object ids are taken to the encoder's resolution by nearest neighbour, each token's 4x4 patch
is labelled with its majority id, and :func:`token_object_table` counts tokens against the
objects of the patches where one object covers at least half the patch. Reported:

- ``tokens_used``: distinct argmax tokens on such foreground patches and on pure background
  patches, against the vocabulary size, and the share of background patches on the most
  common background token;
- ``argmax`` and ``sampled``: the mutual information between token and object id over the
  foreground patches, and its share of the object id's entropy (1: the token names the
  object; 0: it says nothing of it), for the argmax token and for a token drawn from the
  dVAE's distribution (the ``target_tokens="sample"`` targets; :func:`mutual_information`
  of the expected counts), with the mean entropy of that distribution;
- ``per_object``: each object id's four most frequent argmax tokens and their shares;
- ``pairs_sharing_a_slot``: a test of whether the slots merge objects the tokens do not tell
  apart. Each object id gets its most frequent argmax token; for every pair of objects present
  in a frame, the pair shares a slot when both objects' majority slot (slot-attention argmax,
  random initial slots of key 0) is the same. Reported per group (touching or apart in the
  mask's 4-neighbourhood; the same or different majority tokens): pairs and the share that
  share a slot (:func:`pairs_sharing_a_slot`);
- ``colour_from_argmax_tokens``: per object id, its mean colour in the frames (uint8 scale)
  and in the dVAE's decoding of the one-hot argmax tokens, with the squared error per pixel
  (summed over RGB, [0, 1] scale): whether colour survives tokens that several objects share.
"""

from __future__ import annotations

import datetime
import sys

import jax
import jax.numpy as jnp
import numpy as np

from experiments.common import (
    masks_at_resolution,
    slate_run_parser,
    slate_runs_with_masks,
    write_result,
)
from roca_jax.fg_ari import majority_slots, object_pairs, touching_matrix
from roca_jax.slate import Slate, attention_labels, make_model, preprocess

#: a token's patch is an object's when that object covers at least this share of it
MAJORITY = 0.5


def patch_labels(masks: np.ndarray, resolution: int, patch: int = 4) -> tuple:
    """Object ids ``masks [N, H, W]`` -> ``(majority id [N, G, G], its share of the patch
    [N, G, G])`` for the ``patch`` x ``patch`` patches of the mask taken to ``resolution`` by
    nearest neighbour (``G = resolution / patch``)."""
    masks = np.asarray(masks)
    if masks.ndim != 3 or resolution % patch:
        raise ValueError(f"masks {masks.shape} must be [N, H, W] and resolution={resolution} "
                         f"a multiple of patch={patch}")
    ids = masks_at_resolution(masks, resolution)
    n, g = len(ids), resolution // patch
    cells = ids.reshape(n, g, patch, g, patch).transpose(0, 1, 3, 2, 4).reshape(n, g, g, -1)
    counts = np.stack([(cells == k).sum(-1) for k in range(int(ids.max()) + 1)], -1)
    return counts.argmax(-1), counts.max(-1) / cells.shape[-1]


def token_object_table(token_probs: np.ndarray, objects: np.ndarray) -> np.ndarray:
    """Expected counts ``[V, num_ids]`` of token against object: ``token_probs [M, V]`` (a
    one-hot row per patch for the argmax token, the dVAE's distribution for a drawn one),
    ``objects [M]`` (integer ids)."""
    token_probs, objects = np.asarray(token_probs, np.float64), np.asarray(objects)
    if token_probs.ndim != 2 or objects.shape != token_probs.shape[:1]:
        raise ValueError(f"token_probs {token_probs.shape} and objects {objects.shape}: "
                         "expected [M, V] and [M]")
    table = np.zeros((token_probs.shape[1], int(objects.max()) + 1))
    np.add.at(table.T, objects, token_probs)
    return table


def mutual_information(table: np.ndarray) -> tuple[float, float]:
    """``(I(token; object), H(object))`` in nats of the joint counts ``table [V, num_ids]``."""
    p = np.asarray(table, np.float64)
    if p.sum() <= 0:
        raise ValueError("the table is empty: no patch to count")
    p = p / p.sum()
    pt, po = p.sum(1, keepdims=True), p.sum(0, keepdims=True)
    nz = p > 0
    mi = float(np.sum(p[nz] * np.log(p[nz] / (pt @ po)[nz])))
    h = float(-np.sum(po[po > 0] * np.log(po[po > 0])))
    return max(mi, 0.0), h


def pairs_sharing_a_slot(labels: np.ndarray, ids: np.ndarray, object_token: dict,
                         num_slots: int) -> dict:
    """``labels [N, H, W]`` (slot per pixel), ``ids [N, H, W]`` (object id per pixel, 0 the
    background), ``object_token`` (id -> its token) -> ``{group: {"pairs", "share"}}`` over
    every pair of objects present in a frame, grouped as ``"touching"``/``"apart"`` (a
    4-neighbour pixel pair of the two, :func:`~roca_jax.fg_ari.touching_matrix`) and ``"same
    token"``/``"different token"``; ``share`` is the fraction of the group's pairs whose
    majority slots (:func:`~roca_jax.fg_ari.majority_slots`) are the same."""
    labels, ids = np.asarray(labels), np.asarray(ids)
    if labels.shape != ids.shape or ids.ndim != 3:
        raise ValueError(f"labels {labels.shape} and ids {ids.shape} must both be [N, H, W]")
    num_ids = int(ids.max()) + 1
    slot, present = (np.asarray(a) for a in majority_slots(labels, ids, num_slots, num_ids))
    touch = np.asarray(touching_matrix(ids, num_ids))
    token = np.array([object_token.get(k, -1) for k in range(num_ids)])  # -1: no token
    i, j, both, same_slot = object_pairs(slot, present)  # [N, pairs]
    same_token = np.broadcast_to(token[i] == token[j], both.shape)
    counts = {}
    for near, near_name in ((True, "touching"), (False, "apart")):
        for same, same_name in ((True, "same token"), (False, "different token")):
            sel = both & (touch[:, i, j] == near) & (same_token == same)
            if sel.any():
                counts[f"{near_name}, {same_name}"] = {
                    "pairs": int(sel.sum()), "share": round(float(same_slot[sel].mean()), 4)}
    return dict(sorted(counts.items()))


def token_report(config, params, frames: np.ndarray, masks: np.ndarray,
                 batch: int = 64) -> dict:
    """The module docstring's report for one encoder's ``params`` on ``frames``/``masks``."""
    model, r, v = make_model(config), config.resolution, config.vocab_size

    @jax.jit
    def dvae_pass(params, frames):  # the frames as encoded, their log-probabilities, and
        x = preprocess(frames, r)   # the decoding of their one-hot argmax tokens
        lp = model.apply(params, x, method=lambda m, x: m.dvae.encode(x))
        z = jax.nn.one_hot(jnp.argmax(lp, -1), v)
        return x, lp, model.apply(params, z, method=lambda m, z: m.dvae.decode(z))

    parts = [[np.asarray(a) for a in dvae_pass(params, frames[i:i + batch])]
             for i in range(0, len(frames), batch)]
    x, lp, y = (np.concatenate([p[j] for p in parts]) for j in range(3))
    lp, y = lp.reshape(-1, v), np.clip(y, 0.0, 1.0)
    major, share = (a.reshape(-1) for a in patch_labels(masks, r))
    probs, argmax = np.exp(lp), lp.argmax(-1)
    fg = (major > 0) & (share >= MAJORITY)
    bg = (major == 0) & (share == 1.0)
    if not fg.any():
        raise ValueError("no foreground patch in these frames")
    onehot = np.eye(v)[argmax]
    out = {"vocab_size": v, "foreground_patches": int(fg.sum()),
           "background_patches": int(bg.sum())}
    out["tokens_used"] = {
        "foreground": int(np.unique(argmax[fg]).size),
        "background": int(np.unique(argmax[bg]).size) if bg.any() else 0,
        "background_top_token_share": (round(float(np.bincount(argmax[bg]).max() / bg.sum()),
                                             4) if bg.any() else None)}
    entropy = -np.sum(probs * np.log(np.maximum(probs, 1e-30)), -1)
    for name, rows in (("argmax", onehot), ("sampled", probs)):
        mi, h = mutual_information(token_object_table(rows[fg], major[fg]))
        out[name] = {"mutual_information_nats": round(mi, 4), "object_entropy_nats": round(h, 4),
                     "share_of_object_entropy": round(mi / h, 4) if h > 0 else None}
    out["sampled"]["mean_entropy_nats"] = {"foreground": round(float(entropy[fg].mean()), 4),
                                           "background": (round(float(entropy[bg].mean()), 4)
                                                          if bg.any() else None)}
    table = token_object_table(onehot[fg], major[fg])
    out["per_object"] = {
        str(k): {"patches": int(table[:, k].sum()),
                 "top_tokens": [[int(t), round(float(table[t, k] / table[:, k].sum()), 3)]
                                for t in np.argsort(-table[:, k])[:4] if table[t, k] > 0]}
        for k in range(1, table.shape[1]) if table[:, k].sum() > 0}
    object_token = {int(k): o["top_tokens"][0][0] for k, o in out["per_object"].items()}
    ids = masks_at_resolution(masks, r)
    out["colour_from_argmax_tokens"] = {
        str(k): {"frames": [round(float(c), 1) for c in x[ids == k].mean(0) * 255],
                 "decoded": [round(float(c), 1) for c in y[ids == k].mean(0) * 255],
                 "squared_error_per_pixel": round(float(((y[ids == k] - x[ids == k]) ** 2)
                                                        .sum(-1).mean()), 5)}
        for k in object_token}

    @jax.jit
    def slot_labels(params, frames):
        _, attention = model.apply(params, preprocess(frames, r), None, method=Slate.encode,
                                   rngs={"slots": jax.random.key(0)})
        return attention_labels(attention.reshape(-1, config.num_slots, r, r),
                                *masks.shape[1:])

    labels = np.concatenate([np.asarray(slot_labels(params, frames[i:i + batch]))
                             for i in range(0, len(frames), batch)])
    out["object_token"] = {str(k): t for k, t in object_token.items()}
    out["pairs_sharing_a_slot"] = pairs_sharing_a_slot(labels, masks, object_token,
                                                       config.num_slots)
    return out


def main(argv=None) -> dict:
    parser, parse = slate_run_parser(__doc__.splitlines()[0])
    args = parse(argv)
    rows = []
    for run_dir, config, params, frames, masks in slate_runs_with_masks(parser, args):
        row = {"run_dir": run_dir, "task": config.task, "resolution": config.resolution,
               "frames": len(frames), **token_report(config, params, frames, masks)}
        rows.append(row)
        used, a, s = row["tokens_used"], row["argmax"], row["sampled"]
        print(f"{run_dir}: {used['foreground']} of {row['vocab_size']} tokens on foreground "
              f"patches, {used['background']} on background; the token carries "
              f"{a['share_of_object_entropy']:.3f} of the object id's entropy (argmax), "
              f"{s['share_of_object_entropy']:.3f} (sampled)", flush=True)
    argv = sys.argv[1:] if argv is None else argv
    return write_result({"command": " ".join(["python -m experiments.dvae_token_objects",
                                              *argv]),
                         "device": jax.devices()[0].device_kind,
                         "date": datetime.date.today().isoformat(), "rows": rows}, args.out)


if __name__ == "__main__":
    main()
