"""ROCA objectives: world model (eq. 10) and SAC critic, actor and temperature (eqs. 2-4, 9).

Every loss is a pure function of explicit arguments and returns ``(loss, metrics)``.

Parameter layout. Parameters are Flax variable dicts as ``Module.init`` returns them
(``{"params": ...}``); :func:`init_params` builds all of them.

- ``wm_params = {"transition": ..., "reward": ...}``, plus ``"continue"`` when the models have
  a continue predictor (:func:`make_models` ``continue_model=True``);
- ``value_params``: the two critics' value models (double Q), stacked along a leading axis of
  size 2 and applied with ``jax.vmap``; the target value params have the same layout;
- ``shared_world_model=True`` (the paper's text, default): one world model, unstacked, serves
  both critics; ``False`` (the authors' prototype): ``wm_params`` is stacked along a leading
  axis of 2 as well and critic i uses world model i, with its own Polyak target copy
  ``target_wm_params``.

Actions enter the graph networks as vectors: one-hot for discrete actions, raw for continuous.
"""

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from roca_jax.networks import (
    ContinuousActor,
    DiscreteActor,
    RewardModel,
    TransitionModel,
    ValueModel,
    sample_tanh_gaussian,
)

Params = Any
Metrics = dict[str, jax.Array]


@struct.dataclass
class Transition:
    """A replay batch. ``terminated`` is 1.0 only for true terminations (no bootstrap);
    truncated steps carry 0.0 and their real final observation in ``next_obs``.

    ``obs, next_obs: [B, K, D]``; ``action: [B] int32`` (discrete) or ``[B, A] float32``;
    ``reward, terminated: [B] float32``.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array


@dataclasses.dataclass(frozen=True)
class Models:
    """The Flax modules of one agent. ``action_size`` is the number of actions (discrete) or
    the action dimension (continuous); either way it is the length of the action vector."""

    transition: TransitionModel
    reward: RewardModel
    value: ValueModel
    actor: DiscreteActor | ContinuousActor
    discrete: bool
    action_size: int
    #: The continue predictor of the paper's appendix, or None (the main text's eq. 9): a
    #: network of the reward model's shape whose output is the logit of c(z, a), the
    #: probability that the episode goes on after a; then Q = R + gamma c V(z + dz).
    continuation: RewardModel | None = None


def make_models(
    discrete: bool,
    action_size: int,
    *,
    hidden: int = 512,
    num_layers: int = 3,
    embed_dim: int = 512,
    head_hidden: int = 512,
    action_in_edges: bool = True,
    action_in_nodes: bool = True,
    dtype: Any = None,
    continue_model: bool = False,
) -> Models:
    """Models with the paper's sizes by default; ``action_in_*`` are the ablation switches of
    the action-conditioned world model (transition, reward and continue predictor);
    ``continue_model`` adds the continue predictor (:attr:`Models.continuation`)."""
    models = assemble_models(discrete, action_size,
                             dict(hidden=hidden, num_layers=num_layers, dtype=dtype),
                             embed_dim, head_hidden, action_in_edges, action_in_nodes)
    # The reward model's own definition: Flax modules hold no parameters, so the continue
    # predictor is a second network of that shape with params of its own (init_params).
    return dataclasses.replace(models, continuation=models.reward) if continue_model else models


#: The module classes of :func:`assemble_models`: transition, reward, value, discrete actor,
#: continuous actor.
GNN_CLASSES = (TransitionModel, RewardModel, ValueModel, DiscreteActor, ContinuousActor)


def assemble_models(discrete: bool, action_size: int, gnn: dict, embed_dim: int,
                    head_hidden: int, action_in_edges: bool, action_in_nodes: bool,
                    classes: tuple = GNN_CLASSES) -> Models:
    """The five networks from ``classes`` (:data:`GNN_CLASSES` or variants with the same
    fields): every one gets the GNN fields ``gnn``; the pooled ones (reward, value, actor) also
    ``embed_dim`` and ``head_hidden``; the world model (transition, reward) the action
    switches."""
    transition, reward, value, discrete_actor, continuous_actor = classes
    pooled = dict(gnn, embed_dim=embed_dim, head_hidden=head_hidden)
    actions = dict(action_in_edges=action_in_edges, action_in_nodes=action_in_nodes)
    actor_cls = discrete_actor if discrete else continuous_actor
    return Models(
        transition=transition(**gnn, **actions),
        reward=reward(**pooled, **actions),
        value=value(**pooled),
        actor=actor_cls(action_size, **pooled),
        discrete=discrete,
        action_size=action_size,
    )


def action_vector(models: Models, action: jax.Array) -> jax.Array:
    """GNN action input ``[batch..., A]``: one-hot of ``[batch...]`` ints, or the raw vector."""
    if models.discrete:
        return jax.nn.one_hot(action, models.action_size)
    return action.astype(jnp.float32)


#: What :func:`init_params` folds into the world model's key for the continue predictor's
#: ("cont" in ASCII).
CONTINUE_KEY_DATA = 0x636F6E74


def init_params(
    models: Models, key: jax.Array, obs: jax.Array, shared_world_model: bool = True
) -> tuple[Params, Params, Params]:
    """``(wm_params, value_params, actor_params)`` in the layout of this module's docstring,
    from an example observation ``obs: [batch..., K, D]``."""
    k_wm, k_value, k_actor = jax.random.split(key, 3)
    if models.discrete:
        action = action_vector(models, jnp.zeros(obs.shape[:-2], jnp.int32))
    else:
        action = jnp.zeros((*obs.shape[:-2], models.action_size), jnp.float32)

    def init_wm(k):
        k_t, k_r = jax.random.split(k)
        wm = {
            "transition": models.transition.init(k_t, obs, action),
            "reward": models.reward.init(k_r, obs, action),
        }
        if models.continuation is not None:
            # Its own key, folded in, so that the other networks start as they do without
            # it. Not 1: fold_in(k, i) equals split(k)[i] for small i, the reward model's key.
            k_c = jax.random.fold_in(k, CONTINUE_KEY_DATA)
            wm["continue"] = models.continuation.init(k_c, obs, action)
        return wm

    wm_params = (
        init_wm(k_wm) if shared_world_model else jax.vmap(init_wm)(jax.random.split(k_wm, 2))
    )
    value_params = jax.vmap(lambda k: models.value.init(k, obs))(jax.random.split(k_value, 2))
    return wm_params, value_params, models.actor.init(k_actor, obs)


def predict(
    models: Models, wm_params: Params, z: jax.Array, action_vec: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """One world model's ``(R(z, a) [..], z + dz(z, a) [.., K, D])`` (eqs. 5-6), unstacked."""
    reward = models.reward.apply(wm_params["reward"], z, action_vec)
    next_z = models.transition.apply(wm_params["transition"], z, action_vec)
    return reward, next_z


def continue_logit(models: Models, wm_params: Params, z: jax.Array,
                   action_vec: jax.Array) -> jax.Array:
    """The continue predictor's logit of c(z, a) ``[..]``, in float32; one world model,
    unstacked. Only for models with a continue predictor."""
    return models.continuation.apply(wm_params["continue"], z, action_vec).astype(jnp.float32)


def _discount(models: Models, wm_params: Params, z: jax.Array, action_vec: jax.Array,
              gamma: float):
    """``gamma`` times the predicted probability of going on, ``gamma c(z, a)``, or ``gamma``
    alone for models without a continue predictor."""
    if models.continuation is None:
        return gamma
    return gamma * jax.nn.sigmoid(continue_logit(models, wm_params, z, action_vec))


def q_values(
    models: Models,
    wm_params: Params,
    value_params: Params,
    z: jax.Array,
    action_vec: jax.Array,
    gamma: float,
) -> jax.Array:
    """One critic, ``Q(z, a) = R(z, a) + gamma * V(z + dz(z, a))`` (eq. 9), or with a continue
    predictor ``R + gamma c(z, a) V(z + dz)``.

    Unstacked params; batch dims of ``z: [.., K, D]`` and ``action_vec: [.., A]`` broadcast.
    """
    reward, next_z = predict(models, wm_params, z, action_vec)
    discount = _discount(models, wm_params, z, action_vec, gamma)
    return reward + discount * models.value.apply(value_params, next_z)


def double_q_values(
    models: Models,
    wm_params: Params,
    value_params: Params,
    z: jax.Array,
    action_vec: jax.Array,
    gamma: float,
    shared_world_model: bool = True,
) -> jax.Array:
    """Both critics' Q (eq. 9), ``[2, batch...]``, for either arrangement.

    With a shared world model, R and dz are computed once and only V is evaluated twice.
    """
    if not shared_world_model:
        return jax.vmap(q_values, in_axes=(None, 0, 0, None, None, None))(
            models, wm_params, value_params, z, action_vec, gamma
        )
    reward, next_z = predict(models, wm_params, z, action_vec)
    values = jax.vmap(models.value.apply, in_axes=(0, None))(value_params, next_z)
    return reward + _discount(models, wm_params, z, action_vec, gamma) * values


def _double_q_all_actions(
    models: Models,
    wm_params: Params,
    value_params: Params,
    z: jax.Array,
    gamma: float,
    shared_world_model: bool,
) -> jax.Array:
    """Both critics' Q for every discrete action: ``z: [batch..., K, D]`` ->
    ``[2, batch..., num_actions]``.

    The one-hot rows, shaped ``[A, 1, ..., 1, A]``, broadcast against the batch dims, so the
    slots are not copied per action.
    """
    num_actions, batch_ndim = models.action_size, z.ndim - 2
    every_action = jnp.eye(num_actions).reshape(num_actions, *(1,) * batch_ndim, num_actions)
    q = double_q_values(models, wm_params, value_params, z, every_action, gamma, shared_world_model)
    return jnp.moveaxis(q, 1, -1)


def _discrete_policy(models: Models, actor_params: Params, z: jax.Array):
    """``(probs, log_probs)``, each ``[B, num_actions]``."""
    log_probs = jax.nn.log_softmax(models.actor.apply(actor_params, z), axis=-1)
    return jnp.exp(log_probs), log_probs


def _sample_continuous(models: Models, actor_params: Params, z: jax.Array, key: jax.Array):
    """Reparameterised ``(action [B, A], log_prob [B])``."""
    mean, log_std = models.actor.apply(actor_params, z)
    return sample_tanh_gaussian(mean, log_std, key)


def _sample_errors(models: Models, wm_params: Params, z, action_vec, reward, next_z):
    """One world model's per-sample ``(||z + dz - z'||^2, (R(z, a) - r)^2)``, ``[batch...]``
    each; the squared norm is summed over the K slots and D features (eq. 10)."""
    predicted, predicted_next = predict(models, wm_params, z, action_vec)
    return (jnp.sum(jnp.square(predicted_next - next_z), axis=(-2, -1)),
            jnp.square(predicted - reward))


def _copy_errors(z, next_z):
    """Per-sample ``||z' - z||^2`` over the K slots and D features, in float32: the
    transition error of a model that predicts no change."""
    change = jnp.asarray(next_z, jnp.float32) - jnp.asarray(z, jnp.float32)
    return jnp.sum(jnp.square(change), axis=(-2, -1))


def world_model_errors(
    models: Models,
    wm_params: Params,
    z: jax.Array,
    action_vec: jax.Array,
    reward: jax.Array,
    next_z: jax.Array,
    shared_world_model: bool = True,
) -> dict[str, jax.Array]:
    """Per-sample terms of :func:`world_model_loss`, ``[batch...]`` each, in its metrics'
    units: ``transition`` (``||z + dz - z'||^2``), ``reward`` (``(R(z, a) - r)^2``) and
    ``transition_copy`` (``||z' - z||^2``, the error of predicting no change); with stacked
    world models each is summed over the two. On transitions the policy makes now (not
    replayed ones), they say whether the model is right where the actor steers it."""
    if shared_world_model:
        transition, reward_err = _sample_errors(models, wm_params, z, action_vec, reward, next_z)
    else:
        transition, reward_err = jax.tree_util.tree_map(
            lambda x: jnp.sum(x, axis=0),
            jax.vmap(_sample_errors, in_axes=(None, 0, None, None, None, None))(
                models, wm_params, z, action_vec, reward, next_z))
    copy = _copy_errors(z, next_z) * (1 if shared_world_model else 2)
    return {"transition": transition, "reward": reward_err, "transition_copy": copy}


def world_model_loss(
    wm_params: Params,
    batch: Transition,
    models: Models,
    beta_t: float = 1.0,
    beta_r: float = 1.0,
    shared_world_model: bool = True,
    *,
    beta_c: float | jax.Array = 1.0,
) -> tuple[jax.Array, Metrics]:
    """``J_WM = E[beta_T ||z + dz - z'||^2 + beta_R (R(z, a) - r)^2]`` (eq. 10).

    With a continue predictor, ``+ beta_C BCE(c(z, a), 1 - d)``: the binary cross-entropy of
    its logit against "the episode went on" (``d`` = ``batch.terminated``; a step cut by the
    time limit went on), metric ``continue_loss``.

    The transition term is the squared Euclidean norm of eq. 10, i.e. summed over the K slots
    and D features, then averaged over the batch; the reward term is averaged over the batch.
    With stacked world models (``shared_world_model=False``) the two models' losses, and their
    metrics, are summed: each model's gradient is then exactly that of its own loss.

    Metric ``transition_copy_loss``: the transition term of a model that predicts no change
    (``dz = 0``), in the same units (times two with stacked models), so that
    ``transition_loss / transition_copy_loss`` says how much of the slots' change the model
    predicts (1: none of it). It does not enter the loss.
    """

    action_vec = action_vector(models, batch.action)

    def single(params):
        transition, reward = _sample_errors(models, params, batch.obs, action_vec,
                                            batch.reward, batch.next_obs)
        terms = {"transition_loss": jnp.mean(transition), "reward_loss": jnp.mean(reward)}
        if models.continuation is not None:
            logit = continue_logit(models, params, batch.obs, action_vec)
            terms["continue_loss"] = jnp.mean(
                binary_cross_entropy(logit, 1.0 - batch.terminated))
        return terms

    terms = (
        single(wm_params)
        if shared_world_model
        else jax.tree_util.tree_map(jnp.sum, jax.vmap(single)(wm_params))
    )
    loss = beta_t * terms["transition_loss"] + beta_r * terms["reward_loss"]
    if "continue_loss" in terms:
        loss = loss + beta_c * terms["continue_loss"]
    copy = jnp.mean(_copy_errors(batch.obs, batch.next_obs)) * (1 if shared_world_model else 2)
    return loss, {**terms, "transition_copy_loss": jax.lax.stop_gradient(copy)}


def binary_cross_entropy(logit: jax.Array, label: jax.Array) -> jax.Array:
    """Elementwise ``-[y log sigmoid(x) + (1 - y) log(1 - sigmoid(x))]``, computed stably as
    ``max(x, 0) - x y + log(1 + exp(-|x|))``."""
    return jnp.maximum(logit, 0.0) - logit * label + jnp.log1p(jnp.exp(-jnp.abs(logit)))


def soft_bellman_target(
    batch: Transition,
    q_next: jax.Array,
    log_prob: jax.Array,
    alpha: jax.Array,
    gamma: float,
    entropy_backup: float | jax.Array = 1.0,
    probs: jax.Array | None = None,
) -> jax.Array:
    """The critics' target ``y = r + gamma (1 - d) V(z')``, detached, from the target critics'
    ``q_next [2, ...]`` at the next state and the policy's log-probabilities there.

    Discrete (``probs`` and ``log_prob`` of every action, ``q_next [2, B, A]``): the exact
    ``V = sum_a' pi(a'|z') [min_i Q_i(z', a') - w alpha log pi(a'|z')]``. Continuous
    (``probs`` None; ``log_prob [B]`` of one draw ``a'``, ``q_next [2, B]``):
    ``V = min_i Q_i(z', a') - w alpha log pi(a'|z')``. ``w = entropy_backup``: 1 is SAC's
    soft backup, 0 backs up rewards only (:func:`critic_loss`). Shared by every critic loss.
    """
    soft_value = jnp.min(q_next, axis=0) - entropy_backup * alpha * log_prob
    if probs is not None:
        soft_value = jnp.sum(probs * soft_value, axis=-1)
    return jax.lax.stop_gradient(batch.reward + gamma * (1.0 - batch.terminated) * soft_value)


def critic_loss(
    value_params: Params,
    target_value_params: Params,
    wm_params: Params,
    actor_params: Params,
    log_alpha: jax.Array,
    batch: Transition,
    key: jax.Array,
    models: Models,
    gamma: float,
    shared_world_model: bool = True,
    target_wm_params: Params | None = None,
    *,
    entropy_backup: float | jax.Array = 1.0,
) -> tuple[jax.Array, Metrics]:
    """Soft Bellman residual of both critics (eq. 2 with the critic of eq. 9).

    ``J_Q = sum_i mean_B (Q_i(z, a) - y)^2`` -- the paper's eq. 2 without SAC's factor 1/2.
    Discrete target, exact over every next action (the world model is run at z' for all A):
    ``y = r + gamma (1 - d) sum_a' pi(a'|z') [min_i Q_targ_i(z', a') - alpha log pi(a'|z')]``;
    continuous target with one reparameterised draw ``a' ~ pi(z')`` (``key``):
    ``y = r + gamma (1 - d) [min_i Q_targ_i(z', a') - alpha log pi(a'|z')]``.
    ``Q_targ_i`` uses the target value models and the current world model, or with
    ``shared_world_model=False`` the target world models ``target_wm_params`` (ignored when
    shared). Only ``value_params`` receive gradients: the world model learns from eq. 10 alone.

    ``entropy_backup`` scales the ``alpha log pi`` term of the target: 1 is SAC's soft backup
    (the paper's eq. 2), 0 backs up the reward alone, so the critic values the policy's
    rewards and no future entropy bonus -- the "backup_entropy=False" of some SAC codes. The
    actor and temperature losses keep the entropy either way.
    """
    if shared_world_model:
        target_wm_params = wm_params
    elif target_wm_params is None:
        raise ValueError("shared_world_model=False needs target_wm_params")
    wm_params, target_wm_params, target_value_params, actor_params, log_alpha = (
        jax.lax.stop_gradient(
            (wm_params, target_wm_params, target_value_params, actor_params, log_alpha)
        )
    )
    alpha = jnp.exp(log_alpha)

    if models.discrete:
        probs, log_probs = _discrete_policy(models, actor_params, batch.next_obs)
        q_next = _double_q_all_actions(
            models, target_wm_params, target_value_params, batch.next_obs, gamma, shared_world_model
        )
        target = soft_bellman_target(batch, q_next, log_probs, alpha, gamma, entropy_backup,
                                     probs)
    else:
        next_action, next_log_prob = _sample_continuous(models, actor_params, batch.next_obs, key)
        q_next = double_q_values(
            models,
            target_wm_params,
            target_value_params,
            batch.next_obs,
            next_action,
            gamma,
            shared_world_model,
        )
        target = soft_bellman_target(batch, q_next, next_log_prob, alpha, gamma, entropy_backup)

    q = double_q_values(
        models,
        wm_params,
        value_params,
        batch.obs,
        action_vector(models, batch.action),
        gamma,
        shared_world_model,
    )
    loss = jnp.sum(jnp.mean(jnp.square(q - target), axis=-1))
    return loss, {
        "critic_loss": loss,
        "q1_mean": q[0].mean(),
        "q2_mean": q[1].mean(),
        "target_mean": target.mean(),
    }


def actor_loss(
    actor_params: Params,
    value_params: Params,
    wm_params: Params,
    log_alpha: jax.Array,
    batch: Transition,
    key: jax.Array,
    models: Models,
    gamma: float,
    shared_world_model: bool = True,
) -> tuple[jax.Array, Metrics]:
    """``J_pi = E_z E_{a ~ pi}[alpha log pi(a|z) - min_i Q_i(z, a)]`` (eq. 3).

    Discrete: the inner expectation is exact, ``sum_a pi(a|z) [alpha log pi(a|z) - min_i Q_i]``
    with Q for every action. Continuous: one reparameterised draw (``key``); the gradient
    reaches the actor through the action, via R, dz and V, whose parameters (like alpha's) get
    none. ``entropy`` is the exact policy entropy (discrete) or ``-log pi(a|z)`` of the draw.
    """
    value_params, wm_params, log_alpha = jax.lax.stop_gradient((value_params, wm_params, log_alpha))
    alpha = jnp.exp(log_alpha)
    if models.discrete:
        probs, log_probs = _discrete_policy(models, actor_params, batch.obs)
        q = _double_q_all_actions(
            models, wm_params, value_params, batch.obs, gamma, shared_world_model
        )
        per_state = jnp.sum(probs * (alpha * log_probs - jnp.min(q, axis=0)), axis=-1)
        entropy = -jnp.sum(probs * log_probs, axis=-1)
    else:
        action, log_prob = _sample_continuous(models, actor_params, batch.obs, key)
        q = double_q_values(
            models, wm_params, value_params, batch.obs, action, gamma, shared_world_model
        )
        per_state = alpha * log_prob - jnp.min(q, axis=0)
        entropy = -log_prob
    loss = per_state.mean()
    return loss, {"actor_loss": loss, "entropy": entropy.mean()}


def temperature_loss(
    log_alpha: jax.Array,
    actor_params: Params,
    batch: Transition,
    key: jax.Array,
    models: Models,
    target_entropy: float,
) -> tuple[jax.Array, Metrics]:
    """``J(alpha) = E_z E_{a ~ pi}[-alpha (log pi(a|z) + H_target)]`` (eq. 4).

    ``alpha = exp(log_alpha)``; the loss is linear in alpha itself, as eq. 4 is written (not in
    log_alpha, as some SAC codes use), and the policy is held fixed.
    Discrete (Christodoulou 2019): the expectation over actions is exact, which gives
    ``alpha * (H(pi(.|z)) - H_target)`` averaged over the batch (``key`` unused). Continuous:
    one draw, ``-alpha (log pi(a|z) + H_target)`` averaged over the batch. Either way alpha
    falls while the entropy is above its target and rises below it.
    """
    actor_params = jax.lax.stop_gradient(actor_params)
    alpha = jnp.exp(log_alpha)
    if models.discrete:
        probs, log_probs = _discrete_policy(models, actor_params, batch.obs)
        entropy = -jnp.sum(probs * log_probs, axis=-1)
    else:
        _, log_prob = _sample_continuous(models, actor_params, batch.obs, key)
        entropy = -log_prob
    loss = jnp.mean(alpha * (entropy - target_entropy))
    return loss, {"alpha": alpha, "temperature_loss": loss, "entropy": entropy.mean()}
