"""Foreground adjusted Rand index (FG-ARI) of a segmentation, batched and jittable.

The adjusted Rand index (Hubert and Arabie, 1985) between two labelings of the same points,
from their contingency table ``n_ij`` (points with true label i and predicted label j), its row
sums ``a_i`` and column sums ``b_j``, over ``n`` points::

    index    = sum_ij C(n_ij, 2)
    expected = sum_i C(a_i, 2) * sum_j C(b_j, 2) / C(n, 2)
    maximum  = (sum_i C(a_i, 2) + sum_j C(b_j, 2)) / 2
    ARI      = (index - expected) / (maximum - expected)

FG-ARI counts only the foreground points: pixels whose ground-truth id is not ``background``.
Conventions: when ``maximum == expected`` with at least two foreground pixels (both labelings
put every pixel in one cluster, or every pixel in its own) the labelings agree and the value
is 1; with fewer than two foreground pixels no pair exists and the value is NaN
(:func:`mean_fg_ari` skips those).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def _pairs(x):
    return x * (x - 1.0) / 2.0


def _ari(pred, true, num_pred: int, num_true: int, counted):
    """ARI per image over the points where ``counted`` (float ``[B, P]``, 0 or 1) is 1."""
    pred_1h = jax.nn.one_hot(pred, num_pred, dtype=jnp.float32)  # [B, P, Kp]
    true_1h = jax.nn.one_hot(true, num_true, dtype=jnp.float32) * counted[..., None]
    table = jnp.einsum("bpi,bpj->bij", true_1h, pred_1h)  # exact small integers in float32
    rows = jnp.sum(table, axis=2)
    cols = jnp.sum(table, axis=1)
    n = jnp.sum(counted, axis=1)
    index = jnp.sum(_pairs(table), axis=(1, 2))
    sum_a = jnp.sum(_pairs(rows), axis=1)
    sum_b = jnp.sum(_pairs(cols), axis=1)
    expected = sum_a * sum_b / jnp.maximum(_pairs(n), 1.0)
    maximum = 0.5 * (sum_a + sum_b)
    denom = maximum - expected
    safe = jnp.where(denom == 0, 1.0, denom)
    ari = jnp.where(denom == 0, 1.0, (index - expected) / safe)
    return jnp.where(n < 2, jnp.nan, ari)


def fg_ari(pred: jax.Array, true: jax.Array, num_pred: int, num_true: int,
           background: int = 0) -> jax.Array:
    """FG-ARI per image.

    ``pred``: int ``[B, ...]`` predicted labels in ``[0, num_pred)`` (for SLATE, the argmax
    slot of every pixel); ``true``: int ``[B, ...]`` ground-truth ids in ``[0, num_true)``,
    same shape, ``background`` marking pixels that are not counted. Returns float32 ``[B]``.
    """
    if pred.shape != true.shape:
        raise ValueError(f"pred shape {pred.shape} and true shape {true.shape} differ")
    b = pred.shape[0]
    true = true.reshape(b, -1)
    return _ari(pred.reshape(b, -1), true, num_pred, num_true,
                (true != background).astype(jnp.float32))


def ocrl_ari(attention: jax.Array, true: jax.Array, num_true: int,
             background: int = 0) -> jax.Array:
    """The ``ari`` that the OCRL code (the SLATE the paper uses) logs, per image, for comparing
    with the paper's figure; it is not FG-ARI.

    ``attention``: float ``[B, K, ...]``, each pixel's slot weights (summing to 1 over K);
    ``true``: int ``[B, ...]`` ground-truth ids in ``[0, num_true)``. That code appends the
    foreground mask to the background-zeroed attention maps as a (K+1)-th channel, takes the
    first argmax over the K + 1 channels and scores it with the ARI over *every* pixel. A
    foreground pixel goes to the mask channel (1) unless a slot's weight reaches 1.0 exactly,
    and a background pixel to slot 0, so for slot attention that is not saturated the value
    is the ARI of the foreground/background split alone, whatever the slots do. Returns
    float32 ``[B]``."""
    if attention.shape[:1] + attention.shape[2:] != true.shape:
        raise ValueError(f"attention shape {attention.shape} is not [B, K] + the true shape "
                         f"{true.shape}")
    b, k = attention.shape[:2]
    true = true.reshape(b, -1)
    fg = (true != background).astype(attention.dtype)
    channels = jnp.concatenate([attention.reshape(b, k, -1) * fg[:, None], fg[:, None]], 1)
    pred = jnp.argmax(channels, axis=1)  # ties go to the first channel, as torch.argmax
    return _ari(pred, true, k + 1, num_true, jnp.ones(true.shape, jnp.float32))


def mean_fg_ari(values: jax.Array) -> jax.Array:
    """Mean over the images that have a value (at least two foreground pixels)."""
    return jnp.nanmean(values)


def majority_slots(labels: jax.Array, ids: jax.Array, num_slots: int, num_ids: int):
    """Which slot holds each object: per image and object id, the most frequent predicted
    label over the object's pixels.

    ``labels``, ``ids``: int ``[B, ...]`` (predicted slot per pixel, ground-truth id per pixel)
    -> ``(slot [B, num_ids] int32, present [B, num_ids] bool)``; id 0 (background) is never
    present.
    """
    counts, present = _object_slot_counts(labels, ids, num_slots, num_ids)
    return jnp.argmax(counts, axis=-1).astype(jnp.int32), present


def object_pairs(slot, present):
    """Every pair of object ids ``i < j`` of each image, from :func:`majority_slots`' output
    (numpy, on the host): ``(i, j, both, same)`` with ``i``, ``j`` int ``[P]`` the ids of
    each pair, ``both`` bool ``[B, P]`` where both objects are present and ``same`` bool
    ``[B, P]`` where both are present and on one slot."""
    slot, present = np.asarray(slot), np.asarray(present)
    i, j = np.triu_indices(slot.shape[1], k=1)
    both = present[:, i] & present[:, j]
    return i, j, both, both & (slot[:, i] == slot[:, j])


def _object_slot_counts(labels, ids, num_slots: int, num_ids: int):
    """``(counts [B, num_ids, num_slots], present [B, num_ids])``: per image, how many of
    each object's pixels every slot holds, and which objects (ids other than 0) appear."""
    b = labels.shape[0]
    lab = jax.nn.one_hot(labels.reshape(b, -1), num_slots, dtype=jnp.float32)
    obj = jax.nn.one_hot(ids.reshape(b, -1), num_ids, dtype=jnp.float32)
    counts = jnp.einsum("bpo,bpk->bok", obj, lab)
    present = (jnp.sum(counts, axis=-1) > 0) & (jnp.arange(num_ids) > 0)
    return counts, present


def touching_matrix(ids: jax.Array, num_ids: int) -> jax.Array:
    """Which ids touch, per image: ``ids`` int ``[B, H, W]`` -> bool ``[B, num_ids,
    num_ids]``, symmetric, True at ``(i, j)``, ``i != j``, where a pixel of ``i`` is next to a
    pixel of ``j`` (4-neighbourhood). The background is an id like any other here."""
    if ids.ndim != 3:
        raise ValueError(f"ids must be [B, H, W], got shape {ids.shape}")

    def adjacency(a, b):  # [B, n, n]: neighbouring pixel pairs by (id of a, id of b)
        a1 = jax.nn.one_hot(a.reshape(a.shape[0], -1), num_ids, dtype=jnp.float32)
        b1 = jax.nn.one_hot(b.reshape(b.shape[0], -1), num_ids, dtype=jnp.float32)
        return jnp.einsum("bpi,bpj->bij", a1, b1)

    adj = adjacency(ids[:, :, 1:], ids[:, :, :-1]) + adjacency(ids[:, 1:, :], ids[:, :-1, :])
    adj = adj + jnp.swapaxes(adj, 1, 2)
    return (adj > 0) & ~jnp.eye(num_ids, dtype=bool)


def touching_pairs(ids: jax.Array, num_ids: int, background: int = 0) -> jax.Array:
    """Pairs of distinct objects that touch, per image: ``ids`` int ``[B, H, W]`` (ground-truth
    id per pixel) -> int32 ``[B]``, the number of unordered id pairs ``(i, j)``, ``i != j``,
    neither ``background``, with a pixel of ``i`` next to a pixel of ``j`` (4-neighbourhood).

    On grid worlds objects in neighbouring cells touch; slot attention tends to merge touching
    objects, so FG-ARI split by this count tells merging apart from other failures."""
    touch = touching_matrix(ids, num_ids)
    real = jnp.arange(num_ids) != background
    upper = jnp.triu(jnp.ones((num_ids, num_ids), bool), k=1) & real[:, None] & real[None, :]
    return jnp.sum(touch & upper, axis=(1, 2)).astype(jnp.int32)


def slot_stability(labels_t, ids_t, labels_next, ids_next, num_slots: int, num_ids: int):
    """Objects that stay on their slot between two frames: ``(kept [B], tracked [B])``, where
    ``tracked`` counts objects visible in both frames and ``kept`` those of them whose
    majority slot (:func:`majority_slots`) is the same in both."""
    slot_t, seen_t = majority_slots(labels_t, ids_t, num_slots, num_ids)
    slot_n, seen_n = majority_slots(labels_next, ids_next, num_slots, num_ids)
    both = seen_t & seen_n
    kept = jnp.sum(both & (slot_t == slot_n), axis=-1)
    return kept.astype(jnp.float32), jnp.sum(both, axis=-1).astype(jnp.float32)


def object_binding(labels: jax.Array, ids: jax.Array, num_slots: int, num_ids: int):
    """How whole the objects are in the slots, per image: ``(purity [B], shared [B],
    objects [B])``, float32 sums over the objects present (ids other than 0).

    An object's purity is the fraction of its pixels on its majority slot
    (:func:`majority_slots`): 1 when one slot holds all of it, lower when slots split it.
    ``shared`` counts objects whose majority slot is also another present object's (slots
    that merge objects). FG-ARI falls for either reason; these two tell which."""
    counts, present = _object_slot_counts(labels, ids, num_slots, num_ids)
    total = jnp.sum(counts, axis=-1)
    purity = jnp.where(present, jnp.max(counts, axis=-1) / jnp.maximum(total, 1.0), 0.0)
    slot = jnp.argmax(counts, axis=-1)
    same = (slot[:, :, None] == slot[:, None, :]) & present[:, :, None] & present[:, None, :]
    others = jnp.sum(same, axis=-1) - 1  # present objects other than itself on its slot
    shared = jnp.sum(present & (others > 0), axis=-1)
    return (jnp.sum(purity, axis=-1), shared.astype(jnp.float32),
            jnp.sum(present, axis=-1).astype(jnp.float32))
