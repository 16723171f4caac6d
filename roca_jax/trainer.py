"""``make_train(config)``: ROCA (SAC with a GNN world-model critic) as pure, vmappable functions.

Host-side setup (environment, shapes, networks, optimizers) happens once in
:func:`make_train`; what it returns is pure JAX:

* ``trainer.init(key, config) -> RunnerState``: networks, buffer, environments, and the
  uniform-random prefill of the replay buffer;
* ``trainer.run_chunk(runner, config) -> (runner, metrics)``: ``config.iters_per_eval``
  vectorised environment steps, each followed by ``updates_per_step`` updates, then a greedy
  evaluation over ``eval_episodes`` episodes;
* ``trainer.train(key, config) -> (runner, metrics)``: ``init`` then ``num_evals`` chunks in
  one ``lax.scan``. ``jax.jit(jax.vmap(trainer.train))(keys, stacked_config)`` runs seeds (and
  per-seed numeric hyperparameters, see ``config.stack_configs``) as one program.

Observation encoders: ``obs_mode="state"`` reads the environment's ground-truth object vectors
(``env.object_features``) as slots -- the paper's ROCA:state. Encoders receive the previous
slots too, the hook SLATE's slot pre-initialisation needs.

Episode ends: a termination stores ``terminated=1`` (no bootstrap); a truncation stores 0 and the
*final* state's slots as ``next_obs`` (from ``info["final_state"]``), so it bootstraps from the
real last observation and the world model never pairs a state with the next episode's.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

import envs
from roca_jax.config import TrainConfig
from roca_jax.evaluation import run_episodes
from roca_jax.losses import (
    Models,
    Transition,
    actor_loss,
    critic_loss,
    init_params,
    make_models,
    temperature_loss,
    world_model_loss,
)
from roca_jax.replay import BufferState, ReplayBuffer

Params = Any


@struct.dataclass
class TrainState:
    wm: Params
    values: Params
    target_values: Params
    target_wm: Params  # a copy of ``wm`` kept only in the prototype arrangement
    actor: Params
    log_alpha: jax.Array
    opt_wm: Any
    opt_values: Any
    opt_actor: Any
    opt_alpha: Any
    updates: jax.Array


@struct.dataclass
class RunnerState:
    train: TrainState
    env_state: Any
    buffer: BufferState
    slots: jax.Array  # [num_envs, K, D], the current observation's slots
    key: jax.Array
    env_steps: jax.Array


def _adam(learning_rate=0.0):
    # Learning rates live in the optimizer state, so they can be traced (vmapped) values;
    # ``update`` reads them from the state, whatever is passed here.
    return optax.inject_hyperparams(optax.adam)(learning_rate=learning_rate)


def polyak(target: Params, online: Params, tau) -> Params:
    """``target <- (1 - tau) * target + tau * online``, leaf by leaf."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


@dataclasses.dataclass(frozen=True)
class Trainer:
    config: TrainConfig
    env: Any
    env_params: Any
    models: Models
    buffer: ReplayBuffer
    num_slots: int
    slot_dim: int

    # ----------------------------------------------------------- encoding
    def encode(self, env_state, prev_slots=None) -> jax.Array:
        """Slots ``[num_envs, K, D]`` of a batch of environment states."""
        del prev_slots  # state features need no slot pre-initialisation
        return jax.vmap(self.env.object_features, in_axes=(0, None))(env_state, self.env_params)

    # ------------------------------------------------------------- acting
    def act(self, actor_params, slots, key, greedy=False):
        logits = self.models.actor.apply(actor_params, slots)
        if greedy:
            return jnp.argmax(logits, axis=-1)
        return jax.random.categorical(key, logits)

    def target_entropy(self, config):
        return config.target_entropy_coef * math.log(self.models.action_size)

    # ------------------------------------------------------------- update
    def update(self, ts: TrainState, buffer_state: BufferState, key, config) -> tuple:
        m, shared = self.models, self.config.shared_world_model
        k_sample, k_critic, k_actor, k_alpha = jax.random.split(key, 4)
        batch = self.buffer.sample(buffer_state, k_sample)

        (_, wm_metrics), grads = jax.value_and_grad(world_model_loss, has_aux=True)(
            ts.wm, batch, m, config.beta_transition, config.beta_reward, shared
        )
        upd, opt_wm = _adam().update(grads, ts.opt_wm, ts.wm)
        wm = optax.apply_updates(ts.wm, upd)

        (_, critic_metrics), grads = jax.value_and_grad(critic_loss, has_aux=True)(
            ts.values, ts.target_values, wm, ts.actor, ts.log_alpha, batch, k_critic, m,
            config.gamma, shared, ts.target_wm,
        )
        upd, opt_values = _adam().update(grads, ts.opt_values, ts.values)
        values = optax.apply_updates(ts.values, upd)

        (_, actor_metrics), grads = jax.value_and_grad(actor_loss, has_aux=True)(
            ts.actor, values, wm, ts.log_alpha, batch, k_actor, m, config.gamma, shared
        )
        upd, opt_actor = _adam().update(grads, ts.opt_actor, ts.actor)
        actor = optax.apply_updates(ts.actor, upd)

        (_, alpha_metrics), grads = jax.value_and_grad(temperature_loss, has_aux=True)(
            ts.log_alpha, actor, batch, k_alpha, m, self.target_entropy(config)
        )
        upd, opt_alpha = _adam().update(grads, ts.opt_alpha, ts.log_alpha)
        log_alpha = optax.apply_updates(ts.log_alpha, upd)

        ts = ts.replace(
            wm=wm, values=values, actor=actor, log_alpha=log_alpha,
            target_values=polyak(ts.target_values, values, config.tau),
            target_wm=polyak(ts.target_wm, wm, config.tau) if not shared else ts.target_wm,
            opt_wm=opt_wm, opt_values=opt_values, opt_actor=opt_actor, opt_alpha=opt_alpha,
            updates=ts.updates + 1,
        )
        return ts, {**wm_metrics, **critic_metrics, **actor_metrics, **alpha_metrics}

    # --------------------------------------------------------- env stepping
    def env_step(self, runner: RunnerState, actions, key):
        n = self.config.num_envs
        step = jax.vmap(self.env.step, in_axes=(0, 0, 0, None))
        _, env_state, reward, terminated, truncated, info = step(
            jax.random.split(key, n), runner.env_state, actions, self.env_params
        )
        final_slots = self.encode(info["final_state"], runner.slots)
        transition = Transition(
            obs=runner.slots,
            action=actions.astype(jnp.int32),
            reward=reward,
            next_obs=final_slots,
            terminated=terminated.astype(jnp.float32),
        )
        buffer = self.buffer.add(runner.buffer, transition)
        done = info["done"]
        slots = self.encode(env_state, final_slots)
        runner = runner.replace(env_state=env_state, buffer=buffer, slots=slots,
                                env_steps=runner.env_steps + n)
        episode = {
            "episodes": jnp.sum(done),
            "return_sum": jnp.sum(jnp.where(done, info["episode_return"], 0.0)),
        }
        return runner, episode

    # ----------------------------------------------------------------- init
    def init_train_state(self, key, config: TrainConfig) -> TrainState:
        """Networks, targets (copies of the online networks) and the four optimizers."""
        example = jnp.zeros((1, self.num_slots, self.slot_dim))
        wm, values, actor = init_params(self.models, key, example,
                                        self.config.shared_world_model)
        log_alpha = jnp.log(jnp.asarray(config.init_alpha, jnp.float32))
        return TrainState(
            wm=wm, values=values, target_values=values, target_wm=wm, actor=actor,
            log_alpha=log_alpha,
            opt_wm=_adam(config.lr_world_model).init(wm),
            opt_values=_adam(config.lr_value).init(values),
            opt_actor=_adam(config.lr_actor).init(actor),
            opt_alpha=_adam(config.lr_alpha).init(log_alpha),
            updates=jnp.zeros((), jnp.int32),
        )

    def init(self, key, config: TrainConfig) -> RunnerState:
        c = self.config
        k_params, k_env, k_prefill, key = jax.random.split(key, 4)
        ts = self.init_train_state(k_params, config)
        _, env_state = jax.vmap(self.env.reset, in_axes=(0, None))(
            jax.random.split(k_env, c.num_envs), self.env_params
        )
        slots = self.encode(env_state)
        example_tr = Transition(
            obs=slots[0], action=jnp.zeros((), jnp.int32), reward=jnp.zeros(()),
            next_obs=slots[0], terminated=jnp.zeros(()),
        )
        runner = RunnerState(
            train=ts, env_state=env_state, buffer=self.buffer.init(example_tr), slots=slots,
            key=key, env_steps=jnp.zeros((), jnp.int32),
        )
        space = self.env.action_space(self.env_params)

        def prefill(runner, k):
            k_act, k_step = jax.random.split(k)
            actions = jax.vmap(space.sample)(jax.random.split(k_act, c.num_envs))
            runner, _ = self.env_step(runner, actions, k_step)
            return runner, None

        runner, _ = jax.lax.scan(prefill, runner, jax.random.split(k_prefill, c.prefill_iters))
        return runner

    # ----------------------------------------------------------- training
    def evaluate(self, actor_params, key):
        """``eval_episodes`` episodes with the greedy policy (the actor's most probable action:
        the headline ``eval_return``) and as many with actions sampled from the policy
        (``eval_return_sampled``): a deterministic policy in a deterministic task can repeat a
        blocked move for a whole episode, which the sampled one escapes."""
        def policy(greedy):
            def act(k, obs, state):
                del obs
                z = self.env.object_features(state, self.env_params)
                return self.act(actor_params, z, k, greedy=greedy)
            return act

        k_greedy, k_sampled = jax.random.split(key)
        n, steps = self.config.eval_episodes, int(self.env_params.max_steps)
        out = run_episodes(self.env, self.env_params, policy(True), k_greedy, n, steps)
        sampled = run_episodes(self.env, self.env_params, policy(False), k_sampled, n, steps)
        return {"eval_return": out["return"].mean(), "eval_return_std": out["return"].std(),
                "eval_success": out["success"].mean(),
                "eval_return_sampled": sampled["return"].mean(),
                "eval_success_sampled": sampled["success"].mean()}

    def run_chunk(self, runner: RunnerState, config: TrainConfig):
        c = self.config

        def iteration(runner, _):
            key, k_act, k_step, k_upd = jax.random.split(runner.key, 4)
            actions = self.act(runner.train.actor, runner.slots, k_act)
            runner, episode = self.env_step(runner.replace(key=key), actions, k_step)

            def one_update(ts, k):
                return self.update(ts, runner.buffer, k, config)

            ts, metrics = jax.lax.scan(one_update, runner.train,
                                       jax.random.split(k_upd, c.updates_per_step))
            metrics = jax.tree.map(jnp.mean, metrics)
            return runner.replace(train=ts), (metrics, episode)

        runner, (metrics, episode) = jax.lax.scan(iteration, runner, None, c.iters_per_eval)
        key, k_eval = jax.random.split(runner.key)
        runner = runner.replace(key=key)
        out = jax.tree.map(jnp.mean, metrics)
        episodes = jnp.sum(episode["episodes"])
        out["train_return"] = jnp.sum(episode["return_sum"]) / jnp.maximum(episodes, 1)
        out["train_episodes"] = episodes
        out.update(self.evaluate(runner.train.actor, k_eval))
        out["env_steps"] = runner.env_steps
        out["updates"] = runner.train.updates
        return runner, out

    def train(self, key, config: TrainConfig):
        runner = self.init(key, config)

        def chunk(runner, _):
            return self.run_chunk(runner, config)

        return jax.lax.scan(chunk, runner, None, self.config.num_evals)


def make_train(config: TrainConfig) -> Trainer:
    """Build the environment and networks for ``config`` (validated first, before any
    compilation) and return the :class:`Trainer` with its pure functions."""
    name = envs.resolve_name(config.task)
    env, env_params = envs.make(name)
    discrete = hasattr(env, "num_actions")
    if not discrete:
        raise ValueError(f"task {name!r} has continuous actions, which the trainer does not "
                         "support yet; discrete tasks: the Shapes2D family")
    config = config.replace(task=name).validate(discrete)
    dtype = jnp.bfloat16 if config.compute_dtype == "bfloat16" else None
    models = make_models(
        discrete, env.num_actions, hidden=config.hidden, num_layers=config.num_layers,
        embed_dim=config.embed_dim, head_hidden=config.head_hidden,
        action_in_edges=config.action_in_edges, action_in_nodes=config.action_in_nodes,
        dtype=dtype,
    )
    _, example_state = env.reset(jax.random.key(0), env_params)
    features = jax.eval_shape(env.object_features, example_state, env_params)
    return Trainer(
        config=config, env=env, env_params=env_params, models=models,
        buffer=ReplayBuffer(config.buffer_size, config.batch_size),
        num_slots=features.shape[0], slot_dim=features.shape[1],
    )
