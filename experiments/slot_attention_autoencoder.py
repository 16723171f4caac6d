"""Diagnostic: does our slot encoder bind Shapes2D objects with a pixel decoder?

SLATE's slots cut our frames into regions instead of taking one object each (NOTES.md, issue
5). This separates the encoder from the transformer decoder: the same :class:`SlotEncoder`
(CNN, position embedding, slot attention, with the config's variant and sizes) is trained
with the spatial-broadcast mixture decoder of the original slot attention paper (every slot
decoded alone to RGB and an alpha logit per pixel, alphas normalised over slots, pixel MSE)
on the same stored random-policy frames. If these slots bind (FG-ARI of the slot-attention
argmax near 1), the encoder is sound and the binding problem sits in the SLATE objective or
schedule; if they do not, the encoder is suspect.

    python -m experiments.slot_attention_autoencoder --task navigation5x5 --preset quick \\
        --steps 3000 --out experiments/results/slot_attention_autoencoder_nav5_quick_cpu.json

Prints, every ``--eval-every`` steps, the held-out reconstruction MSE and FG-ARI of both
the slot-attention masks and the decoder's alpha masks.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from experiments.common import write_result
from roca_jax.cli import parse_overrides
from roca_jax.fg_ari import fg_ari, mean_fg_ari
from roca_jax.pretrain import load_val_frames
from roca_jax.slate import (
    SlotEncoder,
    attention_labels,
    make_slate_config,
    position_ramps,
    preprocess,
)
from roca_jax.slate_data import load_or_collect


class BroadcastDecoder(nn.Module):
    """``slots [B, K, D] -> (recon [B, R, R, 3], alpha [B, K, R, R])``: each slot tiled over
    the ``R x R`` grid plus a position embedding, 3x3 convs to RGB + an alpha logit, the
    alphas softmaxed over slots and the slots' RGB mixed with them."""

    resolution: int
    channels: int = 32
    layers: int = 3

    @nn.compact
    def __call__(self, slots):
        b, k, d = slots.shape
        r = self.resolution
        x = jnp.broadcast_to(slots.reshape(b * k, 1, 1, d), (b * k, r, r, d))
        x = x + nn.Dense(d, name="pos")(position_ramps(r, r))
        for i in range(self.layers):
            x = nn.relu(nn.Conv(self.channels, (3, 3), padding="SAME", name=f"conv_{i}")(x))
        x = nn.Conv(4, (3, 3), padding="SAME", name="out")(x).reshape(b, k, r, r, 4)
        alpha = jax.nn.softmax(x[..., 3], axis=1)
        recon = jnp.sum(alpha[..., None] * jax.nn.sigmoid(x[..., :3]), axis=1)
        return recon, alpha


class Autoencoder(nn.Module):
    config: object

    @nn.compact
    def __call__(self, images):
        c = self.config
        slots, attention = SlotEncoder(
            c.num_slots, c.slot_size, c.slot_mlp_hidden, c.num_iterations, c.slot_heads,
            c.slot_epsilon, c.cnn_channels, c.cnn_layers, c.cnn_kernel, c.conv_group_norm,
            c.encoder_variant, name="encoder")(images)
        recon, alpha = BroadcastDecoder(c.resolution, name="decoder")(slots)
        return recon, alpha, attention


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="navigation5x5")
    p.add_argument("--preset", default="quick", choices=("paper", "quick"))
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--lr", type=float, default=4e-4)
    p.add_argument("--warmup", type=int, default=500)
    p.add_argument("--eval-every", type=int, default=500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a SlateConfig field of the preset (repeatable)")
    p.add_argument("--data-root", default="data/slate")
    p.add_argument("--out", default=None, help="JSON file for the curve")
    args = p.parse_args(argv)
    if args.steps < 1 or args.batch < 1 or args.eval_every < 1:
        p.error(f"--steps {args.steps}, --batch {args.batch} and --eval-every "
                f"{args.eval_every} must be positive")

    try:
        config = make_slate_config(args.task, args.preset, **parse_overrides(args.set, p.error))
    except ValueError as err:
        p.error(str(err))
    r, k = config.resolution, config.num_slots
    # The frames SLATE pre-training of this task and preset uses (collected if absent).
    train = load_or_collect(config.task, config.num_frames, config.seed, "train",
                            args.data_root, config.collect_envs)
    val = load_val_frames(config, args.data_root)
    num_ids = int(max(train.masks.max(), val.masks.max())) + 1
    model = Autoencoder(config)
    key = jax.random.key(args.seed)
    params = model.init({"params": key, "slots": key}, jnp.zeros((1, r, r, 3)))
    schedule = optax.linear_schedule(0.0, args.lr, args.warmup)
    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(schedule))
    opt_state = opt.init(params)

    def loss_fn(params, images, key):
        recon, _, _ = model.apply(params, images, rngs={"slots": key})
        return jnp.mean(jnp.sum(jnp.square(recon - images), axis=(1, 2, 3)))

    @jax.jit
    def step(params, opt_state, frames, key):
        loss, grads = jax.value_and_grad(loss_fn)(params, preprocess(frames, r), key)
        updates, opt_state = opt.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    @jax.jit
    def evaluate(params, frames, masks):
        images = preprocess(frames, r)
        recon, alpha, attention = model.apply(params, images,
                                              rngs={"slots": jax.random.key(2**30)})
        masks = masks.astype(jnp.int32)
        h, w = masks.shape[1:]
        att = attention_labels(attention.reshape(-1, k, r, r), h, w)
        alp = attention_labels(alpha, h, w)
        return (jnp.sum(jnp.square(recon - images), axis=(1, 2, 3)),
                fg_ari(att, masks, k, num_ids), fg_ari(alp, masks, k, num_ids))

    rng = np.random.default_rng(args.seed)
    curve, t0 = [], time.time()
    for i in range(1, args.steps + 1):
        idx = rng.integers(0, len(train), args.batch)
        params, opt_state, loss = step(params, opt_state, train.frames[idx],
                                       jax.random.fold_in(key, i))
        if i % args.eval_every == 0 or i == args.steps:
            e = min(config.eval_batch, len(val))
            batches = [evaluate(params, val.frames[s:s + e], val.masks[s:s + e])
                       for s in range(0, len(val) - e + 1, e)]
            mse, ari_att, ari_alpha = zip(*batches, strict=True)
            row = dict(step=i, train_mse=float(loss),
                       val_mse=float(jnp.mean(jnp.concatenate(mse))),
                       fg_ari_attention=float(mean_fg_ari(jnp.concatenate(ari_att))),
                       fg_ari_alpha=float(mean_fg_ari(jnp.concatenate(ari_alpha))),
                       seconds=round(time.time() - t0, 1))
            curve.append(row)
            print(json.dumps(row), flush=True)
    result = dict(command="python -m experiments.slot_attention_autoencoder " + " ".join(
        sys.argv[1:] if argv is None else argv),
        task=args.task, preset=args.preset, device=str(jax.devices()[0]),
        host=platform.node(), jax=jax.__version__, date=time.strftime("%Y-%m-%d"),
        encoder_variant=config.encoder_variant, resolution=r, num_slots=k, curve=curve)
    return write_result(result, args.out)


if __name__ == "__main__":
    main()
