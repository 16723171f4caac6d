"""Slot pre-initialisation through the encoder interface: with the slots of frame t as the
initial slots for frame t + 1, every object stays on its slot.

A briefly trained tiny SLATE does not yet bind objects to slots on a CPU budget (measured:
FG-ARI about 0.2 after 2,400 steps on Navigation3x3), so a test on it could not tell a working
pre-initialisation from a broken one. Instead the encoder's parameters are set by hand so
that SLATE's own encoder computes soft k-means on pixel colours: identity convolutions
(GroupNorm and ReLU keep the colours apart), no position embedding, identity input MLP,
identity key/query/value projections with a sharp key scale, a GRU whose update gate is
closed (the new slot is tanh of the attention-weighted mean) and no residual MLP. Such an
encoder separates Navigation3x3's two objects, and which slot gets which object depends only
on the initial slots -- so the test fails if ``init_slots`` were ignored (objects would then
land on a random slot, about 1/3 of the time on the same one).

The same measurement on a real pre-trained model is part of every validation of
``python -m roca_jax.pretrain`` (``slot_stability`` against ``slot_stability_random``).
"""

import flax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import slate_support

from roca_jax.fg_ari import fg_ari, majority_slots, slot_stability
from roca_jax.slate import SlateEncoder, attention_labels, encode_jit, init_params


def clustering_encoder(config, key_scale: float = 20.0):
    """Encoder parameters ``{"params": {"encoder": ...}}`` (all that ``encode`` reads) that
    make it soft k-means on colours (see the module docstring)."""
    shapes = jax.eval_shape(lambda: init_params(config, jax.random.key(0)))
    enc = flax.traverse_util.flatten_dict(shapes["params"]["encoder"])
    width = enc[("slot_attention", "project_q", "kernel")].shape[0]
    eye = np.eye(width, dtype=np.float32)
    out = {}
    for path, x in enc.items():
        name = "/".join(path)
        value = np.zeros(x.shape, np.float32)
        if path[-1] == "scale":
            value[:] = 1.0
        elif path[0] == "cnn" and path[-1] == "kernel" and x.ndim == 4:
            k = x.shape[0] // 2
            value[k, k] = np.eye(x.shape[2], x.shape[3])
        elif name in ("input_mlp_in/kernel", "input_mlp_out/kernel",
                      "slot_attention/project_q/kernel", "slot_attention/project_v/kernel"):
            value[:] = eye
        elif name == "slot_attention/project_k/kernel":
            value[:] = key_scale * eye
        elif name == "slot_attention/gru/iz/bias":
            value[:] = -30.0  # update gate closed: h' = n
        elif name == "slot_attention/gru/in/kernel":
            value[:] = 0.5 * eye  # n = tanh(updates / 2)
        out[path] = jnp.asarray(value)
    return {"params": {"encoder": flax.traverse_util.unflatten_dict(out)}}


@pytest.fixture(scope="module")
def tracked():
    config = slate_support.config()
    params = clustering_encoder(config)
    data = slate_support.rollout()
    frames, masks, starts = data["frames"], data["masks"], data["episode_start"]
    e = data["num_envs"]
    idx = np.arange(len(frames) - e)
    idx = idx[~starts[idx + e]]  # pairs (t, t + 1) of one episode
    slots_t, maps_t = encode_jit(params, frames[idx], jax.random.key(1), config=config,
                                 return_attention=True)
    _, maps_pre = encode_jit(params, frames[idx + e], jax.random.key(2), slots_t,
                             config=config, return_attention=True)
    _, maps_fresh = encode_jit(params, frames[idx + e], jax.random.key(2), config=config,
                               return_attention=True)
    labels = [attention_labels(m, 30, 30) for m in (maps_t, maps_pre, maps_fresh)]
    ids_t, ids_next = jnp.asarray(masks[idx], jnp.int32), jnp.asarray(masks[idx + e], jnp.int32)
    return dict(config=config, params=params, frames=frames, idx=idx, e=e, labels=labels,
                ids_t=ids_t, ids_next=ids_next, slots_t=slots_t)


def test_the_constructed_encoder_separates_the_two_objects(tracked):
    labels_t, ids_t = tracked["labels"][0], tracked["ids_t"]
    ari = np.asarray(fg_ari(labels_t, ids_t, 3, 3))
    slot, present = majority_slots(labels_t, ids_t, 3, 3)
    both = np.asarray(present[:, 1] & present[:, 2])
    separated = np.asarray(slot[:, 1] != slot[:, 2])[both]
    print(f"FG-ARI {np.nanmean(ari):.3f}, objects on different slots {separated.mean():.3f}")
    assert len(tracked["idx"]) > 150
    assert np.nanmean(ari) > 0.7 and separated.mean() > 0.7


def test_pre_initialised_slots_stay_on_their_objects(tracked):
    labels_t, labels_pre, labels_fresh = tracked["labels"]
    ids_t, ids_next = tracked["ids_t"], tracked["ids_next"]
    slot, present = majority_slots(labels_t, ids_t, 3, 3)
    separated = np.asarray(present[:, 1] & present[:, 2] & (slot[:, 1] != slot[:, 2]))
    kept, seen = (np.asarray(x)[separated] for x in
                  slot_stability(labels_t, ids_t, labels_pre, ids_next, 3, 3))
    kept_fresh, _ = (np.asarray(x)[separated] for x in
                     slot_stability(labels_t, ids_t, labels_fresh, ids_next, 3, 3))
    rate, chance = kept.sum() / seen.sum(), kept_fresh.sum() / seen.sum()
    print(f"objects kept on their slot: {rate:.3f} pre-initialised, {chance:.3f} random init, "
          f"over {int(seen.sum())} objects")
    assert seen.sum() > 200
    assert rate > 0.95
    assert chance < 0.6


def test_the_frozen_encoder_object_gives_the_same_slots(tracked):
    encoder = SlateEncoder(tracked["config"], tracked["params"])
    frames, idx = tracked["frames"], tracked["idx"]
    slots, _ = encoder.with_attention(frames[idx], jax.random.key(1))
    np.testing.assert_allclose(slots, tracked["slots_t"], rtol=1e-6)
    assert (encoder.num_slots, encoder.slot_dim) == (3, 8)


def test_pre_initialised_encodings_can_run_fewer_iterations():
    """``preinit_iterations=1``: images started from given slots run one slot-attention
    iteration (the model with ``num_iterations=1`` from the same slots), images marked
    ``reinit`` run the full ``num_iterations`` from a fresh draw, with the same parameters."""
    config = slate_support.config()
    assert config.num_iterations == 2
    params = slate_support.params()
    frames = slate_support.rollout(64)["frames"][:6]
    key = jax.random.key(4)
    start = encode_jit(params, frames, key, None, config=config)
    reinit = jnp.asarray([False, True, False, False, True, False])
    one = config.replace(preinit_iterations=1)
    got, att = encode_jit(params, frames, key, start, config=one, reinit=reinit,
                          return_attention=True)
    by_one, att_one = encode_jit(params, frames, key, start, config=config.replace(
        num_iterations=1), return_attention=True)
    full, att_full = encode_jit(params, frames, key, start, config=config, reinit=reinit,
                                return_attention=True)
    keep = ~np.asarray(reinit)
    np.testing.assert_allclose(np.asarray(got)[keep], np.asarray(by_one)[keep], rtol=1e-5,
                               atol=1e-6)
    np.testing.assert_allclose(np.asarray(att)[keep], np.asarray(att_one)[keep], rtol=1e-5,
                               atol=1e-6)
    np.testing.assert_allclose(np.asarray(got)[~keep], np.asarray(full)[~keep], rtol=1e-5,
                               atol=1e-6)
    np.testing.assert_allclose(np.asarray(att)[~keep], np.asarray(att_full)[~keep],
                               rtol=1e-5, atol=1e-6)
    assert not np.allclose(np.asarray(got)[keep], np.asarray(full)[keep], atol=1e-3)
    # more iterations than a fresh start runs: the loop runs the larger count
    five = encode_jit(params, frames, key, start, config=config.replace(
        preinit_iterations=5))
    by_five = encode_jit(params, frames, key, start, config=config.replace(
        num_iterations=5))
    np.testing.assert_allclose(five, by_five, rtol=1e-5, atol=1e-6)
    # without init_slots nothing changes
    fresh = encode_jit(params, frames, key, None, config=one)
    np.testing.assert_allclose(fresh, start, rtol=1e-6)
    with pytest.raises(ValueError, match="preinit_iterations=-1 must be a non-negative"):
        config.replace(preinit_iterations=-1).validate()
