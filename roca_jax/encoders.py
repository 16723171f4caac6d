"""Pixel encoders trained online: SAC-CNN's DQN-style CNN and ROCA-CSWM's C-SWM object encoder,
with the losses that train them.

Frames are channels-last ``[batch..., H, W, 3]``; uint8 frames are scaled to [0, 1], float
frames are used as given (so a caller may resize first, e.g. with
:func:`roca_jax.slate.preprocess`). Shapes2D renders 10 pixels per cell (50x50 for the 5x5
tasks, 100x100 for 10x10); Object Reaching renders 64x64.

SAC-CNN (``sac_cnn``). :class:`DQNEncoder` is the Nature-DQN stack (32 8x8/4, 64 4x4/2,
64 3x3/1, all VALID, ReLU) and a Dense layer. Nature-DQN's 84x84 input leaves 7x7 maps; the
small frames here leave 2x2 (50x50) or 4x4 (64x64), which is kept rather than changing the
kernels -- the stack already reaches a one-cell receptive field per map position. Its features
``[batch..., features]`` enter the MLP actor and critic of
:func:`roca_jax.mlp_models.make_sac_slate_models` as a single slot ``[batch..., 1, features]``.
As in SAC-AE / DrQ, the encoder is trained by the critic loss only
(:func:`sac_cnn_critic_loss`: both critics share it); the actor and the temperature read its
features detached (:func:`encode_batch`); the target critics use a Polyak copy of the encoder.

ROCA-CSWM (``roca_cswm``). :class:`CSWMEncoder` follows the paper's appendix: four convs
(32 3x3/1 p1, 32 3x3/1 p1, 32 5x5/2 p1, K 5x5/2 p1) with BatchNorm and ReLU between them, one
feature map per object slot, each flattened and mapped by an MLP shared across slots
(128 -> ReLU -> 128 -> LayerNorm -> ReLU -> D) to ``[batch..., K, D]``. The encoder is trained
only by the contrastive world-model loss :func:`cswm_world_model_loss` (paper eq. 11); the
critic, actor and temperature losses of :mod:`roca_jax.losses` read its slots detached, in
inference mode (BatchNorm running averages), as does acting.
"""

from __future__ import annotations

from typing import Any, Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

from roca_jax.losses import Models, Transition, action_vector, init_params, predict
from roca_jax.mlp_models import QModels, direct_critic_loss, init_q_params

Params = Any
Metrics = dict[str, jax.Array]


def to_float(frames: jax.Array) -> jax.Array:
    """uint8 frames -> float32 in [0, 1]; float frames pass through as float32."""
    frames = jnp.asarray(frames)
    if jnp.issubdtype(frames.dtype, jnp.integer):
        return frames.astype(jnp.float32) / 255.0
    return frames.astype(jnp.float32)


def _flat_batch(frames):
    return frames.reshape(-1, *frames.shape[-3:]), frames.shape[:-3]


# ------------------------------------------------------------------------------ SAC-CNN
class DQNEncoder(nn.Module):
    """Nature-DQN conv stack and a Dense layer: ``[batch..., H, W, C] -> [batch..., features]``.

    ``features`` defaults to Nature-DQN's 512 and is followed by ReLU, as there.
    Needs ``H, W >= 36`` (the stack's VALID receptive field).
    """

    features: int = 512
    dtype: Any = None

    @nn.compact
    def __call__(self, frames: jax.Array) -> jax.Array:
        x, batch = _flat_batch(to_float(frames))
        for i, (ch, k, s) in enumerate([(32, 8, 4), (64, 4, 2), (64, 3, 1)]):
            x = nn.relu(nn.Conv(ch, (k, k), (s, s), padding="VALID", dtype=self.dtype,
                                name=f"conv_{i}")(x))
        x = x.reshape(x.shape[0], -1)
        x = nn.relu(nn.Dense(self.features, dtype=self.dtype, name="dense")(x))
        return x.astype(jnp.float32).reshape(*batch, self.features)


def as_slot(features: jax.Array) -> jax.Array:
    """``[batch..., F] -> [batch..., 1, F]``: a feature vector as a one-slot set."""
    return features[..., None, :]


def encode_batch(encoder: nn.Module, encoder_params: Params, batch: Transition) -> Transition:
    """A pixel batch with ``obs``/``next_obs`` replaced by detached single-slot features
    ``[B, 1, F]``: the input of SAC-CNN's actor and temperature losses
    (:func:`roca_jax.mlp_models.direct_actor_loss`, :func:`roca_jax.losses.temperature_loss`)."""
    encoder_params = jax.lax.stop_gradient(encoder_params)
    return batch.replace(obs=as_slot(encoder.apply(encoder_params, batch.obs)),
                         next_obs=as_slot(encoder.apply(encoder_params, batch.next_obs)))


def sac_cnn_critic_loss(
    critic_params: Params,
    target_critic_params: Params,
    actor_params: Params,
    log_alpha: jax.Array,
    batch: Transition,
    key: jax.Array,
    models: QModels,
    encoder: nn.Module,
    gamma: float,
    *,
    entropy_backup: float | jax.Array = 1.0,
) -> tuple[jax.Array, Metrics]:
    """SAC-CNN critic loss on a pixel batch (``obs, next_obs: [B, H, W, 3]``).

    ``critic_params = {"encoder": encoder variables, "q": two critics stacked on axis 0}``
    (:func:`init_sac_cnn_params`); the target has the same layout. Gradients reach the online
    encoder and both critics through ``Q(enc(s), a)``; the policy at ``s'`` reads the online
    encoder's features detached, the target critics the target encoder's.
    """
    z = as_slot(encoder.apply(critic_params["encoder"], batch.obs))
    z_next = as_slot(encoder.apply(jax.lax.stop_gradient(critic_params["encoder"]),
                                   batch.next_obs))
    z_next_target = as_slot(encoder.apply(target_critic_params["encoder"], batch.next_obs))
    latent = batch.replace(obs=z, next_obs=z_next)
    return direct_critic_loss(critic_params["q"], target_critic_params["q"], actor_params,
                              log_alpha, latent, key, models, gamma, target_next_obs=z_next_target,
                              entropy_backup=entropy_backup)


def init_sac_cnn_params(models: QModels, encoder: nn.Module, key: jax.Array,
                        frames: jax.Array) -> tuple[Params, Params]:
    """``(critic_params, actor_params)`` for SAC-CNN from example frames ``[B, H, W, 3]``:
    ``critic_params = {"encoder": ..., "q": stacked [2]}``."""
    k_enc, k_q = jax.random.split(key)
    enc = encoder.init(k_enc, frames)
    features = jax.eval_shape(encoder.apply, enc, frames)
    q, actor = init_q_params(models, k_q, jnp.zeros((*features.shape[:-1], 1, features.shape[-1])))
    return {"encoder": enc, "q": q}, actor


# ---------------------------------------------------------------------------- ROCA-CSWM
class CSWMEncoder(nn.Module):
    """C-SWM object encoder: ``[batch..., H, W, C] -> [batch..., num_slots, slot_dim]``.

    ``train=True`` normalises with batch statistics and updates the running averages (apply
    with ``mutable=["batch_stats"]``); ``train=False`` uses the running averages. BatchNorm
    momentum 0.9 and epsilon 1e-5 are PyTorch's defaults (C-SWM's code is PyTorch).

    ``final_activation`` acts on the last conv's K object maps: ``"sigmoid"`` as C-SWM's object
    extractor does (maps in [0, 1]), or ``"none"`` (the paper's appendix lists only the
    BatchNorm and ReLU between the layers).
    """

    num_slots: int = 5
    slot_dim: int = 64
    channels: int = 32
    mlp_hidden: int = 128
    final_activation: Literal["sigmoid", "none"] = "sigmoid"

    @nn.compact
    def __call__(self, frames: jax.Array, train: bool = False) -> jax.Array:
        x, batch = _flat_batch(to_float(frames))
        layers = [(self.channels, 3, 1), (self.channels, 3, 1), (self.channels, 5, 2),
                  (self.num_slots, 5, 2)]
        for i, (ch, k, s) in enumerate(layers):
            x = nn.Conv(ch, (k, k), (s, s), padding=((1, 1), (1, 1)), name=f"conv_{i}")(x)
            if i < len(layers) - 1:
                x = nn.BatchNorm(use_running_average=not train, momentum=0.9, epsilon=1e-5,
                                 name=f"bn_{i}")(x)
                x = nn.relu(x)
        if self.final_activation == "sigmoid":
            x = nn.sigmoid(x)
        # [N, h, w, K] -> [N, K, h * w]: one flattened map per slot.
        x = jnp.moveaxis(x, -1, 1).reshape(x.shape[0], self.num_slots, -1)
        x = nn.relu(nn.Dense(self.mlp_hidden, name="mlp_0")(x))
        x = nn.Dense(self.mlp_hidden, name="mlp_1")(x)
        x = nn.relu(nn.LayerNorm(name="mlp_norm")(x))
        x = nn.Dense(self.slot_dim, name="mlp_out")(x)
        return x.reshape(*batch, self.num_slots, self.slot_dim)


def cswm_encode(encoder: CSWMEncoder, params: Params, batch_stats: Params, frames: jax.Array,
                train: bool = False):
    """Slots ``[batch..., K, D]``; with ``train`` also the updated ``batch_stats``."""
    variables = {"params": params, "batch_stats": batch_stats}
    if not train:
        return encoder.apply(variables, frames, train=False)
    slots, updates = encoder.apply(variables, frames, train=True, mutable=["batch_stats"])
    return slots, updates["batch_stats"]


def cswm_energy(x: jax.Array, y: jax.Array, slot_reduce: Literal["sum", "mean"] = "sum",
                scale: float = 1.0) -> jax.Array:
    """``scale * reduce_k sum_d (x - y)^2``: ``[batch..., K, D] -> [batch...]``.

    The defaults are the paper's eq. 11, ``||x - y||^2`` over all slots and features (as ROCA's
    transition term, eq. 10). C-SWM's own energy is ``slot_reduce="mean"``,
    ``scale = 0.5 / sigma^2`` (``sigma = 0.5``: 2.0).
    """
    per_slot = jnp.sum(jnp.square(x - y), axis=-1)
    reduced = jnp.sum(per_slot, -1) if slot_reduce == "sum" else jnp.mean(per_slot, -1)
    return scale * reduced


def contrastive_hinge_loss(
    predicted_next: jax.Array,
    next_z: jax.Array,
    negative_z: jax.Array,
    margin: float = 0.025,
    slot_reduce: Literal["sum", "mean"] = "sum",
    energy_scale: float = 1.0,
) -> tuple[jax.Array, jax.Array]:
    """C-SWM's two terms, each averaged over the batch: ``(positive, negative)`` with
    ``positive = d(z + dz, z')`` and ``negative = max(0, margin - d(z_neg, z'))``.

    All inputs ``[B, K, D]``; ``negative_z`` is a negative sample per row (another state of the
    batch: :func:`permute_negatives`). ``d`` is :func:`cswm_energy`.
    """
    positive = cswm_energy(predicted_next, next_z, slot_reduce, energy_scale)
    distance = cswm_energy(negative_z, next_z, slot_reduce, energy_scale)
    negative = jnp.maximum(0.0, margin - distance)
    return positive.mean(), negative.mean()


def permute_negatives(z: jax.Array, key: jax.Array) -> jax.Array:
    """Negatives by a random permutation of the batch axis (C-SWM's sampling: a row may draw
    itself, with probability 1/B)."""
    return z[jax.random.permutation(key, z.shape[0])]


def cswm_world_model_loss(
    params: Params,
    batch_stats: Params,
    batch: Transition,
    key: jax.Array,
    encoder: CSWMEncoder,
    models: Models,
    beta_t: float = 1.0,
    beta_r: float = 1.0,
    beta_c: float = 1.0,
    margin: float = 0.025,
    slot_reduce: Literal["sum", "mean"] = "sum",
    energy_scale: float = 1.0,
) -> tuple[jax.Array, tuple[Metrics, Params]]:
    """ROCA-CSWM's world-model loss (paper eq. 11) on a pixel batch, training the encoder too:

    ``J = beta_T d(z + dz(z, a), z') + beta_R (R(z, a) - r)^2``
    ``    + beta_C max(0, margin - d(z_neg, z'))``

    with ``z = enc(s)``, ``z' = enc(s')`` (one BatchNorm pass over the 2B frames, in training
    mode) and ``z_neg`` the batch's ``z`` permuted (``key``), ``d`` = :func:`cswm_energy`.
    ``params = {"encoder": encoder params (the "params" collection), "transition": ...,
    "reward": ...}`` -- the shared world model of :mod:`roca_jax.losses` plus the encoder.
    Returns ``(loss, (metrics, new_batch_stats))`` (use ``has_aux=True``).
    """
    b = batch.obs.shape[0]
    frames = jnp.concatenate([batch.obs, batch.next_obs], axis=0)
    slots, new_stats = cswm_encode(encoder, params["encoder"], batch_stats, frames, train=True)
    z, z_next = slots[:b], slots[b:]
    wm = {"transition": params["transition"], "reward": params["reward"]}
    reward, predicted = predict(models, wm, z, action_vector(models, batch.action))
    positive, negative = contrastive_hinge_loss(
        predicted, z_next, permute_negatives(z, key), margin, slot_reduce, energy_scale
    )
    reward_loss = jnp.mean(jnp.square(reward - batch.reward))
    loss = beta_t * positive + beta_r * reward_loss + beta_c * negative
    metrics = {"transition_loss": positive, "reward_loss": reward_loss,
               "contrastive_loss": negative, "wm_loss": loss}
    return loss, (metrics, new_stats)


def init_cswm_params(encoder: CSWMEncoder, models: Models, key: jax.Array,
                     frames: jax.Array) -> tuple[Params, Params, Params, Params]:
    """``(wm_params, batch_stats, value_params, actor_params)`` for ROCA-CSWM from example
    frames ``[B, H, W, 3]``: ``wm_params = {"encoder", "transition", "reward"}`` (trained by
    :func:`cswm_world_model_loss`), value and actor params as :func:`roca_jax.losses.init_params`.
    """
    k_enc, k_rest = jax.random.split(key)
    variables = encoder.init(k_enc, frames, train=False)
    slots = jax.eval_shape(lambda v: encoder.apply(v, frames, train=False), variables)
    wm, values, actor = init_params(models, k_rest, jnp.zeros(slots.shape, slots.dtype))
    return ({"encoder": variables["params"], **wm}, variables["batch_stats"], values, actor)


def cswm_slots_batch(encoder: CSWMEncoder, wm_params: Params, batch_stats: Params,
                     batch: Transition) -> Transition:
    """A pixel batch with ``obs``/``next_obs`` replaced by detached inference-mode slots: the
    input of the critic, actor and temperature losses of :mod:`roca_jax.losses` (whose
    ``wm_params`` are then ``{"transition", "reward"}`` of the same dict)."""
    p, s = jax.lax.stop_gradient((wm_params["encoder"], batch_stats))
    return batch.replace(obs=cswm_encode(encoder, p, s, batch.obs),
                         next_obs=cswm_encode(encoder, p, s, batch.next_obs))
