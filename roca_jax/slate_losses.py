"""SLATE's objective and schedule as pure functions (``shared/REFERENCE.md`` section 3).

* :func:`slate_loss` ``(params, batch, key, config, step) -> (loss, metrics)``: the dVAE
  reconstruction MSE (summed over pixels and channels, averaged over the batch) plus the
  transformer's cross-entropy against the detached hard dVAE tokens (summed over token
  positions, averaged over the batch), the authors' normalisation of both terms.
* :func:`gumbel_temperature`: cosine from ``tau_start`` to ``tau_final`` over ``tau_steps``.
* :func:`make_optimizer`: gradient clipping over all parameters (``grad_clip``, infinity norm
  by default), then one Adam per part via ``optax.multi_transform``: dVAE at a constant
  ``lr_dvae``; encoder (CNN, slot attention, slot projection) and decoder (transformer, token
  dictionary, BOS, positions) with a linear warm-up over ``lr_warmup_steps`` times a decay
  halving every ``lr_half_life`` steps.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import optax

from roca_jax.slate import SlateConfig, make_model, preprocess

Params = Any
Metrics = dict[str, jax.Array]

#: Top-level parameter collection -> optimizer group.
PARAM_GROUPS = {"dvae": "dvae", "encoder": "encoder", "slot_proj": "encoder",
                "decoder": "decoder"}


def gumbel_temperature(step, config: SlateConfig) -> jax.Array:
    """``tau_final + (tau_start - tau_final) * (1 + cos(pi * step / tau_steps)) / 2``, then
    ``tau_final`` from ``tau_steps`` on."""
    step = jnp.asarray(step, jnp.float32)
    progress = jnp.clip(step / jnp.maximum(config.tau_steps, 1e-9), 0.0, 1.0)
    start, final = config.tau_start, config.tau_final
    value = final + 0.5 * (start - final) * (1.0 + jnp.cos(jnp.pi * progress))
    return jnp.where(step >= config.tau_steps, final, value)


def warmup_decay_schedule(base_lr, warmup_steps, half_life):
    """``base * min((step + 1) / warmup, 1) * 0.5 ** (step / half_life)``, as the authors'
    ``linear_warmup``: the first update (step 0) takes ``1 / warmup`` of the rate, the full
    rate is reached at step ``warmup - 1``, and the decay runs from step 0, also during
    warm-up. ``warmup_steps=0``: no warm-up. (Until 2026-12-18 the warm-up was
    ``step / warmup``, one step behind: a first update at rate 0; the committed SLATE
    checkpoints were trained so, a difference of one update in 30k.)"""

    def schedule(count):
        count = jnp.asarray(count, jnp.float32)
        warm = jnp.where(warmup_steps > 0,
                         jnp.minimum((count + 1) / jnp.maximum(warmup_steps, 1e-9), 1.0), 1.0)
        return base_lr * warm * jnp.exp(count / half_life * math.log(0.5))

    return schedule


def clip_by_global_inf_norm(max_norm) -> optax.GradientTransformation:
    """Scale all gradients by ``min(1, max_norm / (max_abs_gradient + 1e-6))`` -- torch's
    ``clip_grad_norm_(params, max_norm, norm_type='inf')`` over every parameter at once."""

    def init_fn(params):
        del params
        return optax.EmptyState()

    def update_fn(updates, state, params=None):
        del params
        norm = global_inf_norm(updates)
        scale = jnp.minimum(1.0, max_norm / (norm + 1e-6))
        return jax.tree.map(lambda g: g * scale, updates), state

    return optax.GradientTransformation(init_fn, update_fn)


def global_inf_norm(tree) -> jax.Array:
    return jnp.max(jnp.stack([jnp.max(jnp.abs(x)) for x in jax.tree.leaves(tree)]))


def param_labels(params: Params) -> Params:
    """The optimizer group of every leaf, from its top-level module name."""
    inner = params["params"]
    unknown = sorted(set(inner) - set(PARAM_GROUPS))
    if unknown:
        raise ValueError(f"parameters {unknown} belong to no optimizer group "
                         f"({sorted(PARAM_GROUPS)})")
    return {"params": {name: jax.tree.map(lambda _, g=PARAM_GROUPS[name]: g, sub)
                       for name, sub in inner.items()}}


def learning_rates(step, config: SlateConfig) -> dict[str, jax.Array]:
    """The three learning rates at optimizer step ``step``."""
    enc = warmup_decay_schedule(config.lr_encoder, config.lr_warmup_steps, config.lr_half_life)
    dec = warmup_decay_schedule(config.lr_decoder, config.lr_warmup_steps, config.lr_half_life)
    return {"lr_dvae": jnp.asarray(config.lr_dvae, jnp.float32), "lr_encoder": enc(step),
            "lr_decoder": dec(step)}


def make_clipper(config: SlateConfig) -> optax.GradientTransformation:
    """Clipping over all parameters together: infinity norm (default) or global L2 norm."""
    if config.clip_norm_type == "inf":
        return clip_by_global_inf_norm(config.grad_clip)
    return optax.clip_by_global_norm(config.grad_clip)


def make_optimizer(config: SlateConfig) -> optax.GradientTransformation:
    """Clipping, then one Adam per parameter group (see the module docstring)."""
    clip = make_clipper(config)
    groups = {
        "dvae": optax.adam(config.lr_dvae),
        "encoder": optax.adam(warmup_decay_schedule(config.lr_encoder, config.lr_warmup_steps,
                                                    config.lr_half_life)),
        "decoder": optax.adam(warmup_decay_schedule(config.lr_decoder, config.lr_warmup_steps,
                                                    config.lr_half_life)),
    }
    return optax.chain(clip, optax.multi_transform(groups, param_labels))


def slate_loss(params: Params, batch: dict, key, config: SlateConfig, step,
               train: bool = True) -> tuple[jax.Array, Metrics]:
    """SLATE's loss on ``batch["frames"]`` (uint8 ``[B, H, W, 3]``).

    ``key`` drives the Gumbel noise, the random slot initialisation and (with ``train``)
    dropout; ``step`` sets the Gumbel temperature. Returns ``(dvae_mse + cross_entropy,
    metrics)``; metrics hold both terms, the temperature and (for FG-ARI) nothing else --
    attention maps come from :func:`roca_jax.slate.encode`.
    """
    images = preprocess(batch["frames"], config.resolution)
    b = images.shape[0]
    tau = gumbel_temperature(step, config)
    k_gumbel, k_slots, k_dropout = jax.random.split(key, 3)
    out = make_model(config).apply(
        params, images, tau, train,
        rngs={"gumbel": k_gumbel, "slots": k_slots, "dropout": k_dropout},
    )
    dvae_mse = jnp.sum(jnp.square(images - out["recon"])) / b
    log_probs = jax.nn.log_softmax(out["logits"], axis=-1)
    # The target tokens' log-probabilities by a one-hot product, not take_along_axis: the same
    # sum, and a gradient without the scatter-add that deterministic GPU kernels serialise.
    picked = log_probs * jax.nn.one_hot(out["tokens"], log_probs.shape[-1], dtype=log_probs.dtype)
    cross_entropy = -jnp.sum(picked) / b
    loss = dvae_mse + cross_entropy
    metrics = {"loss": loss, "dvae_mse": dvae_mse, "cross_entropy": cross_entropy, "tau": tau}
    return loss, metrics
