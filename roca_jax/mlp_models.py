"""Ablation models of the paper's figure "Ablation study": SAC-SLATE, SAC-WM-SLATE, SAC-GNN-SLATE
(and the MLP heads SAC-CNN puts on its CNN features), with the SAC losses of a critic that
predicts ``Q(z, a)`` directly.

Every model reads slots ``z: [batch..., K, D]`` like the ROCA models of
:mod:`roca_jax.networks`, and their batch dims broadcast against the action's the same way,
so the one-hot trick the losses use to score every discrete action at once
(``action: [A, 1, A]`` against ``z: [B, K, D]`` gives ``[A, B]``) works unchanged.

* ``sac_slate`` -- the slots are averaged (``mean_k z_k``, hence invariant to slot order), an
  MLP actor and an MLP critic ``Q(z_mean, a)`` (:func:`make_sac_slate_models`, direct-Q losses
  below).
* ``sac_wm_slate`` -- the monolithic ROCA: the same mean of slots, and the critic is
  ``Q = R(z, a) + gamma V(z + dz(z, a))`` with MLP transition, reward and value models
  (:func:`make_sac_wm_slate_models`). It returns a :class:`roca_jax.losses.Models`, so every loss
  of :mod:`roca_jax.losses` applies as is. The state of this world model is the *pooled*
  vector: the transition predicts ``[batch..., 1, D]`` (one "slot"), so its target must be
  pooled too -- store pooled observations (:func:`pool_slots` at encoding time; the models
  then see K = 1, where the mean is the identity) or pool a sampled batch with
  :func:`pool_batch` before :func:`roca_jax.losses.world_model_loss`.
* ``sac_gnn_slate`` -- ROCA without the world model: the actor is ROCA's GNN actor and the
  critic a pooled action-conditioned GNN, ``Q(z, a) = MLP(mean_i node(z_i, a, sum_j edge))``,
  which is exactly the architecture of :class:`roca_jax.networks.RewardModel`
  (:func:`make_sac_gnn_slate_models`, direct-Q losses below).

Sizes the paper does not give for the ablations (it only says the grid search used ROCA's
ranges) follow ROCA's: MLPs of ``num_layers`` = 3 hidden layers of 512 with LayerNorm and ReLU.

Direct-Q parameter layout (:func:`init_q_params`): ``critic_params`` hold the two critics
(double Q) stacked along a leading axis of 2, applied with ``jax.vmap``; the target critic has
the same layout (a Polyak copy); ``actor_params`` as the actor's ``init`` returns them.
:func:`roca_jax.losses.temperature_loss` applies to :class:`QModels` unchanged (it only reads
``models.actor`` and ``models.discrete``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from roca_jax.losses import Models, Transition, action_vector, soft_bellman_target
from roca_jax.networks import (
    LOG_STD_MAX,
    LOG_STD_MIN,
    MLP,
    ContinuousActor,
    DiscreteActor,
    RewardModel,
    sample_tanh_gaussian,
)

Dtype = Any
Params = Any
Metrics = dict[str, jax.Array]


def pool_slots(z: jax.Array) -> jax.Array:
    """Mean over the slot axis, kept as a single slot: ``[batch..., K, D] -> [batch..., 1, D]``."""
    return jnp.mean(z, axis=-2, keepdims=True)


def pool_batch(batch: Transition) -> Transition:
    """A replay batch with ``obs`` and ``next_obs`` pooled by :func:`pool_slots` (for the
    monolithic world model's transition target)."""
    return batch.replace(obs=pool_slots(batch.obs), next_obs=pool_slots(batch.next_obs))


class ConcatDense(nn.Module):
    """A Dense on ``concat(x, a)`` written as ``x W_x + a W_a + b``, so the batch dims of ``x``
    and ``a`` broadcast (no copy of ``x`` per action). The kernel is the one a Dense on the
    concatenation would hold, ``[F (+A), features]``.

    ``x: [batch..., F]``, ``a: [batch..., A]`` or None -> ``[batch..., features]``.
    """

    features: int
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array, a: jax.Array | None = None) -> jax.Array:
        in_dim = x.shape[-1] + (0 if a is None else a.shape[-1])
        kernel = self.param(
            "kernel", nn.initializers.lecun_normal(), (in_dim, self.features), self.param_dtype
        )
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,), self.param_dtype)
        x, kernel, bias = nn.dtypes.promote_dtype(x, kernel, bias, dtype=self.dtype)
        out = x @ kernel[: x.shape[-1]] + bias
        if a is not None:
            (a,) = nn.dtypes.promote_dtype(a, dtype=kernel.dtype)
            out = out + a @ kernel[x.shape[-1] :]
        return out


class PooledMLP(nn.Module):
    """``MLP(concat(mean_k z_k, a))``: hidden layers Dense -> LayerNorm -> ReLU (the first one a
    :class:`ConcatDense`), then a linear layer to ``out_dim``.

    ``z: [batch..., K, D]``, ``action: [batch..., A]`` or None -> ``[batch..., out_dim]``.
    """

    out_dim: int
    hidden: int = 512
    num_layers: int = 3
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, z: jax.Array, action: jax.Array | None = None) -> jax.Array:
        if self.num_layers < 1:
            raise ValueError(f"num_layers must be >= 1, got {self.num_layers}")
        pooled = jnp.mean(z.astype(jnp.float32), axis=-2)
        h = ConcatDense(self.hidden, self.dtype, self.param_dtype, name="input")(pooled, action)
        h = nn.relu(nn.LayerNorm(dtype=jnp.float32, param_dtype=self.param_dtype,
                                 name="input_norm")(h))
        return MLP([self.hidden] * (self.num_layers - 1), self.out_dim, dtype=self.dtype,
                   param_dtype=self.param_dtype, name="mlp")(h)


class MLPCritic(nn.Module):
    """``Q(z, a) = MLP(mean_k z_k, a)`` (SAC-SLATE, SAC-CNN). ``z: [batch..., K, D]``,
    ``action: [batch..., A]`` -> ``[batch...]``."""

    hidden: int = 512
    num_layers: int = 3
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, z: jax.Array, action: jax.Array) -> jax.Array:
        return PooledMLP(1, self.hidden, self.num_layers, self.dtype, self.param_dtype,
                         name="trunk")(z, action)[..., 0]


# The monolithic world model's reward has the critic's form: an MLP of (mean slots, action).
MLPReward = MLPCritic


class MLPValue(nn.Module):
    """``V(z) = MLP(mean_k z_k)``. ``z: [batch..., K, D]`` -> ``[batch...]``."""

    hidden: int = 512
    num_layers: int = 3
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, z: jax.Array) -> jax.Array:
        return PooledMLP(1, self.hidden, self.num_layers, self.dtype, self.param_dtype,
                         name="trunk")(z)[..., 0]


class MLPTransition(nn.Module):
    """Monolithic residual transition on the pooled state:
    ``z_mean + dz(z_mean, a)``, ``z_mean = mean_k z_k``.

    ``z: [batch..., K, D]``, ``action: [batch..., A]`` -> ``[batch..., 1, D]``: the predicted
    next pooled state as a single slot (compare it with pooled targets, see the module doc).
    """

    hidden: int = 512
    num_layers: int = 3
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, z: jax.Array, action: jax.Array) -> jax.Array:
        delta = PooledMLP(z.shape[-1], self.hidden, self.num_layers, self.dtype,
                          self.param_dtype, name="trunk")(z, action)
        return (pool_slots(z.astype(jnp.float32)) + delta[..., None, :]).astype(jnp.float32)


class MLPDiscreteActor(nn.Module):
    """Categorical logits from the mean of slots. ``z: [batch..., K, D]`` ->
    ``[batch..., num_actions]``."""

    num_actions: int
    hidden: int = 512
    num_layers: int = 3
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, z: jax.Array) -> jax.Array:
        return PooledMLP(self.num_actions, self.hidden, self.num_layers, self.dtype,
                         self.param_dtype, name="trunk")(z)


class MLPContinuousActor(nn.Module):
    """Tanh-Gaussian ``(mean, log_std)`` from the mean of slots, each ``[batch..., action_dim]``;
    a shared trunk with two linear heads, ``log_std`` clipped to [-20, 2]."""

    action_dim: int
    hidden: int = 512
    num_layers: int = 3
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, z: jax.Array) -> tuple[jax.Array, jax.Array]:
        out = PooledMLP(2 * self.action_dim, self.hidden, self.num_layers, self.dtype,
                        self.param_dtype, name="trunk")(z)
        mean, log_std = jnp.split(out, 2, axis=-1)
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


# --------------------------------------------------------------------------- model sets
@dataclasses.dataclass(frozen=True)
class QModels:
    """The Flax modules of a SAC agent whose critic predicts ``Q(z, a)`` directly.

    ``critic(z [batch..., K, D], action_vec [batch..., A]) -> [batch...]``;
    ``actor(z) -> logits`` (discrete) or ``(mean, log_std)`` (continuous).
    """

    critic: nn.Module
    actor: nn.Module
    discrete: bool
    action_size: int


def _mlp_actor(discrete, action_size, mlp):
    return (MLPDiscreteActor if discrete else MLPContinuousActor)(action_size, **mlp)


def make_sac_slate_models(discrete: bool, action_size: int, *, hidden: int = 512,
                          num_layers: int = 3, dtype: Any = None) -> QModels:
    """SAC-SLATE (and SAC-CNN's heads): MLP actor and MLP critic on the mean of the slots."""
    mlp = dict(hidden=hidden, num_layers=num_layers, dtype=dtype)
    return QModels(MLPCritic(**mlp), _mlp_actor(discrete, action_size, mlp), discrete,
                   action_size)


def make_sac_wm_slate_models(discrete: bool, action_size: int, *, hidden: int = 512,
                             num_layers: int = 3, dtype: Any = None) -> Models:
    """SAC-WM-SLATE: ROCA's critic decomposition with MLPs on the mean of the slots. Use with the
    losses of :mod:`roca_jax.losses` (pooled observations, see the module doc)."""
    mlp = dict(hidden=hidden, num_layers=num_layers, dtype=dtype)
    return Models(
        transition=MLPTransition(**mlp),
        reward=MLPReward(**mlp),
        value=MLPValue(**mlp),
        actor=_mlp_actor(discrete, action_size, mlp),
        discrete=discrete,
        action_size=action_size,
    )


def make_sac_gnn_slate_models(discrete: bool, action_size: int, *, hidden: int = 512,
                              num_layers: int = 3, embed_dim: int = 512, head_hidden: int = 512,
                              action_in_edges: bool = True, action_in_nodes: bool = True,
                              dtype: Any = None) -> QModels:
    """SAC-GNN-SLATE: ROCA's GNN actor, and a pooled action-conditioned GNN critic ``Q(z, a)``
    (the architecture of ROCA's reward model) instead of the world-model critic."""
    pooled = dict(hidden=hidden, num_layers=num_layers, embed_dim=embed_dim,
                  head_hidden=head_hidden, dtype=dtype)
    actor_cls = DiscreteActor if discrete else ContinuousActor
    return QModels(
        critic=RewardModel(**pooled, action_in_edges=action_in_edges,
                           action_in_nodes=action_in_nodes),
        actor=actor_cls(action_size, **pooled),
        discrete=discrete,
        action_size=action_size,
    )


# --------------------------------------------------------------------------- direct-Q SAC
def _zero_action(models, batch_shape):
    return jnp.zeros((*batch_shape, models.action_size), jnp.float32)


def init_q_params(models: QModels, key: jax.Array, obs: jax.Array) -> tuple[Params, Params]:
    """``(critic_params, actor_params)``: two critics stacked along a leading axis of 2 and the
    actor, from an example observation ``obs: [batch..., K, D]``."""
    k_critic, k_actor = jax.random.split(key)
    action = _zero_action(models, obs.shape[:-2])
    critic = jax.vmap(lambda k: models.critic.init(k, obs, action))(jax.random.split(k_critic, 2))
    return critic, models.actor.init(k_actor, obs)


def double_q(models: QModels, critic_params: Params, z: jax.Array,
             action_vec: jax.Array) -> jax.Array:
    """Both critics, ``[2, batch...]``; batch dims of ``z`` and ``action_vec`` broadcast."""
    return jax.vmap(models.critic.apply, in_axes=(0, None, None))(critic_params, z, action_vec)


def double_q_all_actions(models: QModels, critic_params: Params, z: jax.Array) -> jax.Array:
    """Both critics for every discrete action: ``z: [batch..., K, D] -> [2, batch..., A]``."""
    num_actions, batch_ndim = models.action_size, z.ndim - 2
    every_action = jnp.eye(num_actions).reshape(num_actions, *(1,) * batch_ndim, num_actions)
    return jnp.moveaxis(double_q(models, critic_params, z, every_action), 1, -1)


def _policy(models, actor_params, z):
    log_probs = jax.nn.log_softmax(models.actor.apply(actor_params, z), axis=-1)
    return jnp.exp(log_probs), log_probs


def direct_critic_loss(
    critic_params: Params,
    target_critic_params: Params,
    actor_params: Params,
    log_alpha: jax.Array,
    batch: Transition,
    key: jax.Array,
    models: QModels,
    gamma: float,
    target_next_obs: jax.Array | None = None,
    *,
    entropy_backup: float | jax.Array = 1.0,
) -> tuple[jax.Array, Metrics]:
    """Soft Bellman residual of both direct critics, ``sum_i mean_B (Q_i(z, a) - y)^2``.

    Targets as :func:`roca_jax.losses.critic_loss`: discrete, exact over next actions,
    ``y = r + gamma (1 - d) sum_a' pi(a'|z') [min_i Q_targ_i(z', a') - alpha log pi(a'|z')]``;
    continuous, one reparameterised draw ``a' ~ pi(z')`` (``key``). The policy reads
    ``batch.next_obs``; the target critics read ``target_next_obs`` when given (SAC-CNN: the
    target encoder's features of the next frame), else ``batch.next_obs``. Only
    ``critic_params`` receive gradients. ``entropy_backup`` scales the target's entropy term
    as in :func:`roca_jax.losses.critic_loss`.
    """
    target_critic_params, actor_params, log_alpha = jax.lax.stop_gradient(
        (target_critic_params, actor_params, log_alpha)
    )
    alpha = jnp.exp(log_alpha)
    z_next = jax.lax.stop_gradient(batch.next_obs)
    z_next_target = z_next if target_next_obs is None else jax.lax.stop_gradient(target_next_obs)
    if models.discrete:
        probs, log_probs = _policy(models, actor_params, z_next)
        q_next = double_q_all_actions(models, target_critic_params, z_next_target)
        target = soft_bellman_target(batch, q_next, log_probs, alpha, gamma, entropy_backup,
                                     probs)
    else:
        mean, log_std = models.actor.apply(actor_params, z_next)
        next_action, next_log_prob = sample_tanh_gaussian(mean, log_std, key)
        q_next = double_q(models, target_critic_params, z_next_target, next_action)
        target = soft_bellman_target(batch, q_next, next_log_prob, alpha, gamma, entropy_backup)
    q = double_q(models, critic_params, batch.obs, action_vector(models, batch.action))
    loss = jnp.sum(jnp.mean(jnp.square(q - target), axis=-1))
    return loss, {"critic_loss": loss, "q1_mean": q[0].mean(), "q2_mean": q[1].mean(),
                  "target_mean": target.mean()}


def direct_actor_loss(
    actor_params: Params,
    critic_params: Params,
    log_alpha: jax.Array,
    batch: Transition,
    key: jax.Array,
    models: QModels,
) -> tuple[jax.Array, Metrics]:
    """``J_pi = E_z E_{a ~ pi}[alpha log pi(a|z) - min_i Q_i(z, a)]`` with the direct critics;
    exact over actions (discrete) or one reparameterised draw (continuous, ``key``). Only
    ``actor_params`` receive gradients; ``batch.obs`` is held fixed."""
    critic_params, log_alpha = jax.lax.stop_gradient((critic_params, log_alpha))
    z = jax.lax.stop_gradient(batch.obs)
    alpha = jnp.exp(log_alpha)
    if models.discrete:
        probs, log_probs = _policy(models, actor_params, z)
        q = double_q_all_actions(models, critic_params, z)
        per_state = jnp.sum(probs * (alpha * log_probs - jnp.min(q, axis=0)), axis=-1)
        entropy = -jnp.sum(probs * log_probs, axis=-1)
    else:
        mean, log_std = models.actor.apply(actor_params, z)
        action, log_prob = sample_tanh_gaussian(mean, log_std, key)
        per_state = alpha * log_prob - jnp.min(double_q(models, critic_params, z, action), axis=0)
        entropy = -log_prob
    loss = per_state.mean()
    return loss, {"actor_loss": loss, "entropy": entropy.mean()}
