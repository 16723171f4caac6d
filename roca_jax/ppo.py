"""OCRL: PPO over frozen slots with a one-layer transformer pooling (the paper's OCRL baseline).

``train = make_ppo_train(env, env_params, config, encode_fn)`` does the host-side setup once and
returns a pure ``train(key) -> (runner, metrics)``: ``config.num_updates`` iterations of one
``lax.scan``, each a rollout of ``num_steps`` vectorised steps (``lax.scan`` over vmapped
environments), GAE, and ``update_epochs`` epochs of shuffled minibatch updates.
``jax.jit(jax.vmap(train))(keys)`` runs seeds as one program.

``encode_fn(obs, env_state, key) -> slots [num_envs, K, D]`` maps a batch of observations (and
the environment states, for ground-truth features) to slots; the encoder is frozen, so only
slots are stored in the rollout. :func:`state_encoder` reads ``env.object_features`` (fast
tests, ROCA:state-like inputs); :func:`slate_encoder` wraps a frozen
:class:`roca_jax.slate.SlateEncoder`.

Model (:class:`OCRLActorCritic`): slots -> linear to ``d_model`` -> a learned CLS token
prepended (zero at the start, as the OCRL code's) -> one transformer encoder layer (8 heads,
post-LN and a ReLU FFN of ``ffn_dim`` 2048 as the OCRL code's
``nn.TransformerEncoderLayer(d_model, nhead)`` with torch's defaults, but no dropout, so that
the rollout's and the update's log-probabilities agree) -> the CLS output, shared by an actor
head and a value head (each one hidden ReLU layer). The slots carry no position embedding, so
the pooling is invariant to slot order. Discrete actions: categorical logits; continuous: a
diagonal Gaussian with state-independent log-std, actions clipped to the box for the
environment only.

Hyperparameters: the paper's tuned OCRL values (entropy 0.01, clip 0.2, 10 epochs, minibatch
32, GAE lambda 0.95, d_model 128, 8 heads); the rest (learning rate 3e-4, gamma 0.99, value
coefficient 0.5, gradient clip 0.5, 128 steps per environment and rollout, per-minibatch
advantage normalisation, unclipped value loss ``mean((R - V)^2)``) are Stable-Baselines3's PPO
defaults, the library the OCRL code builds on. Truncated episodes bootstrap: with
``bootstrap_truncation`` the reward of a truncated (not terminated) step gets
``+ gamma V(final observation)``, as SB3 does for timeouts.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from roca_jax.fields import check_types, static
from roca_jax.masked import map_masked_rows

Params = Any
Metrics = dict[str, jax.Array]
EncodeFn = Callable[[jax.Array, Any, jax.Array], jax.Array]


@struct.dataclass
class PPOConfig:
    """Static fields fix shapes and loop lengths; the others are pytree leaves (vmappable)."""

    #: The rollout of the authors' OCRL runs (Stable-Baselines3 PPO, 4 envs x 2,048 steps).
    #: With 8 x 128, OCRL on Object Reaching from object vectors updated far outside the
    #: clip range (approx KL 0.1-0.3) and never learned; with 4 x 2,048 it reached greedy
    #: success 0.93 (experiments/results/NOTES.md, "Session 33").
    num_envs: int = static(4)
    num_steps: int = static(2048)
    num_updates: int = static(100)
    update_epochs: int = static(10)
    minibatch_size: int = static(32)
    d_model: int = static(128)
    num_heads: int = static(8)
    ffn_dim: int = static(2048)  # torch's default, as OCRL's layer
    head_hidden: int = static(128)
    normalize_advantages: bool = static(True)
    bootstrap_truncation: bool = static(True)
    #: Timed-out episodes' last observations encoded per call for their bootstrap value (only
    #: those rows are encoded: ``roca_jax.masked.map_masked_rows``).
    timeout_encode_rows: int = static(4)
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def num_minibatches(self) -> int:
        return self.batch_size // self.minibatch_size

    def validate(self) -> PPOConfig:
        check_types(self)
        if self.timeout_encode_rows < 1:
            raise ValueError(f"timeout_encode_rows={self.timeout_encode_rows} must be at "
                             "least 1")
        if self.batch_size % self.minibatch_size:
            raise ValueError(f"num_envs * num_steps = {self.batch_size} is not a multiple of "
                             f"minibatch_size = {self.minibatch_size}")
        if self.d_model % self.num_heads:
            raise ValueError(f"d_model {self.d_model} is not a multiple of num_heads "
                             f"{self.num_heads}")
        return self


# ------------------------------------------------------------------------------- model
class TransformerPooling(nn.Module):
    """``[batch..., K, D] -> [batch..., d_model]``: the CLS token's output of one encoder layer
    over ``[CLS, W z_1, ..., W z_K]``."""

    d_model: int = 128
    num_heads: int = 8
    ffn_dim: int = 2048

    @nn.compact
    def __call__(self, slots: jax.Array) -> jax.Array:
        x = nn.Dense(self.d_model, name="input")(slots.astype(jnp.float32))
        cls = self.param("cls", nn.initializers.zeros, (self.d_model,))  # as OCRL's ClsToken
        x = jnp.concatenate([jnp.broadcast_to(cls, (*x.shape[:-2], 1, self.d_model)), x], -2)
        attn = nn.MultiHeadDotProductAttention(self.num_heads, qkv_features=self.d_model,
                                               out_features=self.d_model, name="attention")(x, x)
        x = nn.LayerNorm(name="norm_attention")(x + attn)
        ffn = nn.Dense(self.d_model, name="ffn_out")(nn.relu(nn.Dense(self.ffn_dim,
                                                                      name="ffn_in")(x)))
        x = nn.LayerNorm(name="norm_ffn")(x + ffn)
        return x[..., 0, :]


class OCRLActorCritic(nn.Module):
    """``slots [batch..., K, D] -> (policy, value [batch...])``; ``policy`` is the logits
    ``[batch..., A]`` (discrete) or ``(mean, log_std)``, each ``[batch..., A]`` (continuous)."""

    action_size: int
    discrete: bool = True
    d_model: int = 128
    num_heads: int = 8
    ffn_dim: int = 2048
    head_hidden: int = 128

    @nn.compact
    def __call__(self, slots: jax.Array):
        h = TransformerPooling(self.d_model, self.num_heads, self.ffn_dim, name="pooling")(slots)

        def head(out_dim, scale, name):
            y = nn.relu(nn.Dense(self.head_hidden, name=f"{name}_hidden")(h))
            return nn.Dense(out_dim, kernel_init=nn.initializers.orthogonal(scale),
                            name=f"{name}_out")(y)

        value = head(1, 1.0, "value")[..., 0]
        out = head(self.action_size, 0.01, "policy")
        if self.discrete:
            return out, value
        log_std = self.param("log_std", nn.initializers.zeros_init(), (self.action_size,))
        return (out, jnp.broadcast_to(log_std, out.shape)), value


def _log_prob_entropy(policy, action, discrete: bool):
    """``(log pi(a), entropy)`` per row."""
    if discrete:
        log_probs = jax.nn.log_softmax(policy, axis=-1)
        log_prob = jnp.take_along_axis(log_probs, action[..., None].astype(jnp.int32), -1)[..., 0]
        return log_prob, -jnp.sum(jnp.exp(log_probs) * log_probs, axis=-1)
    mean, log_std = policy
    normal = -0.5 * jnp.square((action - mean) / jnp.exp(log_std)) - log_std
    log_prob = jnp.sum(normal - 0.5 * jnp.log(2.0 * jnp.pi), axis=-1)
    entropy = jnp.sum(log_std + 0.5 * (1.0 + jnp.log(2.0 * jnp.pi)), axis=-1)
    return log_prob, entropy


def _sample(policy, key, discrete: bool):
    if discrete:
        return jax.random.categorical(key, policy)
    mean, log_std = policy
    return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)


# --------------------------------------------------------------------------- GAE, loss
def gae(rewards: jax.Array, values: jax.Array, dones: jax.Array, last_value: jax.Array,
        gamma: float, gae_lambda: float) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimates ``(advantages, returns)``, each ``[T, N]``.

    ``rewards, values, dones: [T, N]`` (``dones[t]``: the episode ended at step t, so
    ``values[t + 1]`` belongs to the next episode); ``last_value: [N]`` is ``V`` of the state
    after the last step. ``delta_t = r_t + gamma (1 - d_t) V_{t+1} - V_t``,
    ``A_t = delta_t + gamma lambda (1 - d_t) A_{t+1}``, ``returns = A + V``.
    """

    def body(carry, step):
        next_adv, next_value = carry
        reward, value, done = step
        live = 1.0 - done
        delta = reward + gamma * live * next_value - value
        adv = delta + gamma * gae_lambda * live * next_adv
        return (adv, value), adv

    _, adv = jax.lax.scan(body, (jnp.zeros_like(last_value), last_value),
                          (rewards, values, dones.astype(jnp.float32)), reverse=True)
    return adv, adv + values


@struct.dataclass
class PPOBatch:
    """Rollout samples, leading dims ``[batch...]``: ``slots [.., K, D]``, ``action [..]``
    (int) or ``[.., A]``, ``log_prob, advantage, returns [..]``."""

    slots: jax.Array
    action: jax.Array
    log_prob: jax.Array
    advantage: jax.Array
    returns: jax.Array


def ppo_loss(params: Params, batch: PPOBatch, model: OCRLActorCritic, clip_eps: float = 0.2,
             vf_coef: float = 0.5, ent_coef: float = 0.01,
             normalize_advantages: bool = True) -> tuple[jax.Array, Metrics]:
    """Clipped PPO objective (SB3 form):
    ``-mean(min(rho A, clip(rho, 1 +- eps) A)) + vf_coef mean((R - V)^2) - ent_coef mean(H)``,
    ``rho = exp(log pi(a) - log pi_old(a))``, A normalised over the minibatch when asked."""
    policy, value = model.apply(params, batch.slots)
    log_prob, entropy = _log_prob_entropy(policy, batch.action, model.discrete)
    adv = batch.advantage
    if normalize_advantages:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    log_ratio = log_prob - batch.log_prob
    ratio = jnp.exp(log_ratio)
    policy_loss = -jnp.mean(jnp.minimum(ratio * adv,
                                        jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * adv))
    value_loss = jnp.mean(jnp.square(batch.returns - value))
    entropy = entropy.mean()
    loss = policy_loss + vf_coef * value_loss - ent_coef * entropy
    return loss, {
        "loss": loss, "policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy,
        "approx_kl": jnp.mean((ratio - 1.0) - log_ratio),
        "clip_fraction": jnp.mean((jnp.abs(ratio - 1.0) > clip_eps).astype(jnp.float32)),
    }


# ----------------------------------------------------------------------------- encoders
def state_encoder(env, env_params) -> EncodeFn:
    """``encode_fn`` reading ground-truth object vectors ``env.object_features``."""
    def encode(obs, env_state, key):
        del obs, key
        return jax.vmap(env.object_features, in_axes=(0, None))(env_state, env_params)
    return encode


def slate_encoder(encoder) -> EncodeFn:
    """``encode_fn`` of a frozen :class:`roca_jax.slate.SlateEncoder` on uint8 frames (a fresh
    random slot initialisation per frame: the transformer pooling needs no slot alignment)."""
    def encode(obs, env_state, key):
        del env_state
        return encoder(obs, key)
    return encode


# ------------------------------------------------------------------------------ training
@struct.dataclass
class PPORunner:
    params: Params
    opt_state: Any
    env_state: Any
    slots: jax.Array  # [num_envs, K, D]
    key: jax.Array
    env_steps: jax.Array


def make_ocrl_model(env, env_params, config: PPOConfig) -> OCRLActorCritic:
    """The actor-critic for ``env``'s action space (discrete when it has ``num_actions``)."""
    discrete = hasattr(env, "num_actions")
    size = env.num_actions if discrete else int(env.action_space(env_params).shape[-1])
    return OCRLActorCritic(size, discrete, config.d_model, config.num_heads, config.ffn_dim,
                           config.head_hidden)


def make_ppo_train(env, env_params, config: PPOConfig, encode_fn: EncodeFn):
    """Host-side setup; returns the pure ``train(key) -> (PPORunner, metrics)``, metrics
    ``[num_updates]`` per key (losses averaged over the update's minibatches; finished
    episodes' ``episode_return_sum`` and ``episodes`` over its rollout; ``env_steps``)."""
    config = config.validate()
    model = make_ocrl_model(env, env_params, config)
    discrete = model.discrete
    space = env.action_space(env_params)
    n, t = config.num_envs, config.num_steps
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def functions(hparams: PPOConfig | None = None):
        """``(init, update)``: ``init(key) -> PPORunner`` and one PPO iteration
        ``update(runner, None) -> (runner, metrics)`` (a ``lax.scan`` body), what ``train``
        scans; the command line runs them in chunks between evaluations."""
        c = config if hparams is None else hparams

        def optimizer():
            return optax.chain(optax.clip_by_global_norm(c.max_grad_norm),
                               optax.adam(c.learning_rate, eps=1e-5))

        def rollout_step(runner: PPORunner, _):
            key, k_act, k_env, k_enc, k_final = jax.random.split(runner.key, 5)
            policy, value = model.apply(runner.params, runner.slots)
            action = _sample(policy, k_act, discrete)
            log_prob, _ = _log_prob_entropy(policy, action, discrete)
            env_action = action if discrete else jnp.clip(action, space.low, space.high)
            obs, env_state, reward, terminated, truncated, info = step(
                jax.random.split(k_env, n), runner.env_state, env_action, env_params)
            slots = encode_fn(obs, env_state, k_enc)
            reward = reward.astype(jnp.float32)
            if config.bootstrap_truncation:
                timeout = jnp.logical_and(truncated, jnp.logical_not(terminated))

                def final_values(chunk, j):
                    frames, states = chunk
                    slots = encode_fn(frames, states, jax.random.fold_in(k_final, j))
                    return model.apply(runner.params, slots)[1]

                final_value = map_masked_rows(
                    final_values, (info["final_observation"], info["final_state"]), timeout,
                    jnp.zeros(n, jnp.float32), config.timeout_encode_rows)
                reward = reward + c.gamma * jax.lax.stop_gradient(final_value) * timeout
            done = jnp.logical_or(terminated, truncated)
            sample = dict(slots=runner.slots, action=action, log_prob=log_prob, value=value,
                          reward=reward, done=done.astype(jnp.float32))
            episode = dict(episode_return_sum=jnp.sum(jnp.where(info["done"],
                                                                info["episode_return"], 0.0)),
                           episodes=jnp.sum(info["done"]))
            runner = runner.replace(env_state=env_state, slots=slots, key=key,
                                    env_steps=runner.env_steps + n)
            return runner, (sample, episode)

        def update_minibatch(carry, batch: PPOBatch):
            params, opt_state = carry
            grads, metrics = jax.grad(ppo_loss, has_aux=True)(
                params, batch, model, c.clip_eps, c.vf_coef, c.ent_coef,
                config.normalize_advantages)
            updates, opt_state = optimizer().update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), metrics

        def update_epoch(carry, key, data: PPOBatch):
            perm = jax.random.permutation(key, config.batch_size)
            shuffled = jax.tree.map(
                lambda x: x[perm].reshape(config.num_minibatches, config.minibatch_size,
                                          *x.shape[1:]), data)
            return jax.lax.scan(update_minibatch, carry, shuffled)

        def update(runner: PPORunner, _):
            runner, (samples, episode) = jax.lax.scan(rollout_step, runner, None, t)
            _, last_value = model.apply(runner.params, runner.slots)
            adv, returns = gae(samples["reward"], samples["value"], samples["done"], last_value,
                               c.gamma, c.gae_lambda)
            data = PPOBatch(slots=samples["slots"], action=samples["action"],
                            log_prob=samples["log_prob"], advantage=adv, returns=returns)
            data = jax.tree.map(lambda x: x.reshape(config.batch_size, *x.shape[2:]), data)
            key, k_epochs = jax.random.split(runner.key)
            (params, opt_state), metrics = jax.lax.scan(
                lambda carry, k: update_epoch(carry, k, data), (runner.params, runner.opt_state),
                jax.random.split(k_epochs, config.update_epochs))
            out = jax.tree.map(jnp.mean, metrics)
            out.update(jax.tree.map(jnp.sum, episode))
            runner = runner.replace(params=params, opt_state=opt_state, key=key)
            out["env_steps"] = runner.env_steps
            return runner, out

        def init(key: jax.Array) -> PPORunner:
            k_params, k_env, k_enc, key = jax.random.split(key, 4)
            obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(
                jax.random.split(k_env, n), env_params)
            slots = encode_fn(obs, env_state, k_enc)
            params = model.init(k_params, slots)
            return PPORunner(params=params, opt_state=optimizer().init(params),
                             env_state=env_state, slots=slots, key=key,
                             env_steps=jnp.zeros((), jnp.int32))

        return init, update

    def train(key: jax.Array, hparams: PPOConfig | None = None):
        """``hparams``: optional numeric overrides, a :class:`PPOConfig` whose pytree leaves
        (learning rate, gamma, clip, coefficients) replace ``config``'s -- vmap it to sweep
        them; shapes and loop lengths always come from ``config``."""
        init, update = functions(hparams)
        return jax.lax.scan(update, init(key), None, config.num_updates)

    train.functions = functions
    train.model = model
    return train


def greedy_action(model: OCRLActorCritic, params: Params, slots: jax.Array, space) -> jax.Array:
    """The policy's most probable action (discrete) or its clipped mean (continuous)."""
    policy, _ = model.apply(params, slots)
    if model.discrete:
        return jnp.argmax(policy, axis=-1)
    return jnp.clip(policy[0], space.low, space.high)
