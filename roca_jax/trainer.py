"""``make_train(config)``: ROCA (SAC with a GNN world-model critic) as pure, vmappable functions.

Host-side setup (environment, shapes, networks, optimizers) happens once in
:func:`make_train`; what it returns is pure JAX:

* ``trainer.init(key, config) -> RunnerState``: networks, buffer, environments
  (``trainer.start``), and the uniform-random prefill of the replay buffer
  (``trainer.prefill``);
* ``trainer.train_step(runner, config) -> (runner, (metrics, episode counts))``: one
  vectorised environment step (act, step, encode, store) and ``updates_per_step`` updates;
* ``trainer.run_chunk(runner, config) -> (runner, metrics)``: ``config.iters_per_eval``
  train steps, then an evaluation over ``eval_episodes`` episodes (``trainer.evaluate``);
* ``trainer.train(key, config) -> (runner, metrics)``: ``init`` then ``num_evals`` chunks in
  one ``lax.scan``. ``jax.jit(jax.vmap(trainer.train))(keys, stacked_config)`` runs seeds (and
  per-seed numeric hyperparameters, see ``config.stack_configs``) as one program.

Observation encoders (``config.obs_mode``):

* ``"state"`` reads the environment's ground-truth object vectors (``env.object_features``) as
  slots -- the paper's ROCA:state;
* ``"slots"`` reads pixels through the frozen pre-trained SLATE (``roca_jax.slate``), the
  paper's ROCA. Every step encodes the parallel environments' frames (their observations,
  which are ``env.render``'s images) with slot attention started from each environment's
  slots of the previous step (slot pre-initialisation), and from SLATE's random
  initialisation ``mu + exp(log_sigma) * N(0, 1)`` (:meth:`Trainer.fresh_slots`) in
  environments that were just reset. The fresh draws come from the step's key, threaded
  through the scan carry, so a run is a pure function of its seed. SLATE's parameters are
  constants of the compiled program: no optimizer sees them and no gradient reaches them --
  except for ``roca_slate_online`` (below).

``roca_slate_online`` (the paper's ROCA:SLATE(online), its distribution-shift experiment):
SLATE starts from the task's frozen checkpoint and trains on, its parameters and optimizer
state in ``TrainState.extra`` (``{"slate", "opt_slate"}``, so checkpoints and ``--resume``
carry them). Every update takes one SLATE gradient step on the sampled batch's ``frames``
(``pretrain.slate_step``: the pre-training loss, dVAE MSE + token cross-entropy, and its
optimizer, clipping and one Adam per part, freshly initialised) with the pre-training
schedule held where it ends its warm-up (:func:`slate_online_config`); then re-encodes the
batch with the updated SLATE -- ``obs`` slots from the frames with slot attention started from
the stored slots, ``next_obs`` from the next frames started from those ``obs`` slots (slot
pre-initialisation) -- detached, so the ROCA losses do not train SLATE. Acting, storing and
evaluation encode with the current SLATE (:meth:`Trainer.slate_params_of`), the frozen copy
(``Trainer.encoder``) only initialises it. As in every slots run, a train step acts on the slots
its previous environment step encoded, so those were encoded by the SLATE of that moment (one
train step's updates earlier).

Agents (``config.algo``): ROCA and the SAC-based comparison systems share this loop; see
``make_algo_models`` (networks), :meth:`Trainer.update` (the losses; ``_update_direct_q`` for
critics that predict Q directly) and :meth:`Trainer.policy_params` / :meth:`Trainer.act`
(acting through the ALGO's encoder and actor). ``obs_mode="pixels"`` (``sac_cnn``,
``roca_cswm``) stores the raw uint8 frames as observations; their online encoder's
parameters (and C-SWM's BatchNorm averages, ``TrainState.extra``) are part of the train state,
so checkpoints and ``--resume`` carry them.

Episode ends: a termination stores ``terminated=1`` (no bootstrap); a truncation stores 0 (1
with ``bootstrap_truncation=False``) and the *final* observation's slots as ``next_obs`` (from
``info["final_state"]`` / ``info["final_observation"]``), so it bootstraps from the real last
observation and the world model never pairs a state with the next episode's. In slots mode
the final frame's slots are pre-initialised from the previous step's too, and the next
episode's first frame is encoded separately from fresh slots (only for the environments whose
episode ended: :meth:`Trainer.first_slots`).

Actions: discrete tasks sample the categorical policy (greedy evaluation: its most probable
action); continuous tasks (Object Reaching) the tanh-squashed Gaussian (greedy evaluation:
``tanh(mean)``), stored in the buffer as float32 vectors.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

import envs
from roca_jax import encoders as enc_lib
from roca_jax import mlp_models, sparse
from roca_jax import slate as slate_lib
from roca_jax.config import TrainConfig
from roca_jax.evaluation import run_encoded_episodes, unseen_colour_params
from roca_jax.losses import (
    Models,
    Transition,
    action_vector,
    actor_loss,
    critic_loss,
    double_q_values,
    init_params,
    make_models,
    temperature_loss,
    world_model_errors,
    world_model_loss,
)
from roca_jax.masked import map_masked_rows
from roca_jax.networks import deterministic_action, sample_tanh_gaussian
from roca_jax.pretrain import slate_step
from roca_jax.replay import BufferState, ReplayBuffer
from roca_jax.slate_losses import learning_rates, make_optimizer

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
    #: State an ALGO keeps beyond its parameters: ``roca_cswm``'s BatchNorm running
    #: averages; ``roca_slate_online``'s SLATE, ``{"slate": params, "opt_slate": optimizer
    #: state}``; None (no leaves) otherwise.
    extra: Any = None


@struct.dataclass
class FrameTransition:
    """A replay row with the raw frames beside the slots (``config.store_frames``):
    ``frames`` is the uint8 ``[H, W, 3]`` image ``transition.obs`` was encoded from,
    ``next_frames`` that of ``transition.next_obs`` (the finished episode's last frame at an
    episode end)."""

    transition: Transition
    frames: jax.Array
    next_frames: jax.Array


def _widen_observations(batch):
    """A sampled replay batch with observation vectors stored in bfloat16
    (``replay_dtype``) cast back to float32; uint8 frames and float32 rows pass unchanged."""
    inner = batch.transition if isinstance(batch, FrameTransition) else batch
    widen = lambda x: x.astype(jnp.float32) if x.dtype == jnp.bfloat16 else x
    inner = inner.replace(obs=widen(inner.obs), next_obs=widen(inner.next_obs))
    return batch.replace(transition=inner) if isinstance(batch, FrameTransition) else inner


@struct.dataclass
class RunnerState:
    train: TrainState
    env_state: Any
    buffer: BufferState
    slots: jax.Array  # [num_envs, K, D], the current observation's slots
    key: jax.Array
    env_steps: jax.Array
    #: ``[num_envs, H, W, 3]`` uint8, the current observations, kept only with
    #: ``config.store_frames`` (else None).
    frames: jax.Array | None = None


def _adam(learning_rate=0.0):
    # Learning rates live in the optimizer state, so they can be traced (vmapped) values;
    # ``update`` reads them from the state, whatever is passed here.
    return optax.inject_hyperparams(optax.adam)(learning_rate=learning_rate)


def _adam_step(loss_fn, params, opt_state, *args):
    """One Adam step on ``loss_fn(params, *args) -> (loss, aux)``: ``(params, opt_state,
    aux)`` (the learning rate is read from ``opt_state``, see :func:`_adam`)."""
    (_, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, *args)
    updates, opt_state = _adam().update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, aux


def polyak(target: Params, online: Params, tau) -> Params:
    """``target <- (1 - tau) * target + tau * online``, leaf by leaf."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


#: Uniform random actions the evaluation ranks by the critic at each start state
#: (continuous tasks; discrete ones rank every action): :meth:`Trainer.candidate_actions`.
Q_CANDIDATES = 32


def q_action_spread(q_greedy: jax.Array, q_candidates: jax.Array) -> dict:
    """How the critic ranks actions at ``n`` states, from the greedy action's Q ``[n]`` and
    candidate actions' Q ``[n, M]``: ``eval_q_spread``, the mean over states of the
    candidates' range ``max - min``, and ``eval_q_greedy_gap``, the mean of
    ``max(0, max_candidates - Q_greedy)``."""
    best = jnp.max(q_candidates, axis=-1)
    return {"eval_q_spread": jnp.mean(best - jnp.min(q_candidates, axis=-1)),
            "eval_q_greedy_gap": jnp.mean(jnp.maximum(best - q_greedy, 0.0))}


#: ALGOs whose critic predicts ``Q(z, a)`` directly (``roca_jax.mlp_models``): no world model,
#: critic / actor / temperature optimisers (``TrainState.wm`` is an empty dict).
DIRECT_Q_ALGOS = ("sac_slate", "sac_gnn_slate", "sac_cnn")
#: ALGOs with ROCA's GNN models (switches from the config).
GNN_ALGOS = ("roca", "roca_no_tuning", "roca_no_action_edge", "roca_no_action_node",
             "roca_cswm", "roca_slate_online")


def slate_online_config(config: slate_lib.SlateConfig) -> slate_lib.SlateConfig:
    """The SLATE config ``roca_slate_online`` trains with: the checkpoint's, with the
    pre-training schedule held constant where its warm-up ends -- the Gumbel temperature at
    its final value ``tau_final``, and each learning rate at its value at step
    ``lr_warmup_steps`` (``learning_rates``: the dVAE's constant one; the encoder's and
    decoder's at the end of the linear warm-up, including the decay so far). The fine-tuning
    continues a converged model, so neither the warm-up nor the temperature anneal starts
    again; a constant rate also keeps it independent of how long the agent trains."""
    lrs = learning_rates(config.lr_warmup_steps, config)
    return config.replace(
        lr_dvae=float(lrs["lr_dvae"]), lr_encoder=float(lrs["lr_encoder"]),
        lr_decoder=float(lrs["lr_decoder"]), lr_warmup_steps=0.0, lr_half_life=math.inf,
        tau_start=float(config.tau_final))


def _rows(mask: jax.Array, like: jax.Array) -> jax.Array:
    """``mask [n]`` shaped to broadcast against ``like [n, ...]``."""
    return mask.reshape(mask.shape + (1,) * (like.ndim - 1))


@dataclasses.dataclass(frozen=True)
class Trainer:
    config: TrainConfig
    env: Any
    env_params: Any
    models: Models
    buffer: ReplayBuffer
    num_slots: int
    slot_dim: int
    #: The frozen SLATE of slots mode (None in state mode).
    encoder: slate_lib.SlateEncoder | None = None
    #: ``obs_mode="pixels"``: the encoder trained online (``sac_cnn``: ``DQNEncoder``,
    #: ``roca_cswm``: ``CSWMEncoder``), and the frames' ``[H, W, 3]`` shape.
    pixel_encoder: Any = None
    frame_shape: tuple = ()
    #: ``roca_slate_online``: the SLATE config its online steps use
    #: (:func:`slate_online_config`); None otherwise.
    online_slate: slate_lib.SlateConfig | None = None

    @property
    def pixels(self) -> bool:
        """Whether observations are read through SLATE (``obs_mode="slots"``)."""
        return self.config.obs_mode == "slots"

    @property
    def raw_pixels(self) -> bool:
        """Whether the observations are the raw frames (``obs_mode="pixels"``): the buffer
        holds uint8 frames and the ALGO's online encoder reads them at acting and update."""
        return self.config.obs_mode == "pixels"

    @property
    def algo(self) -> str:
        return self.config.algo

    @property
    def direct_q(self) -> bool:
        return self.algo in DIRECT_Q_ALGOS

    # ----------------------------------------------------------- encoding
    def state_slots(self, env_state) -> jax.Array:
        """Ground-truth object vectors ``[n, K, D]`` of a batch of states (state mode)."""
        return jax.vmap(self.env.object_features, in_axes=(0, None))(env_state, self.env_params)

    @property
    def slate_online(self) -> bool:
        """Whether SLATE trains online (``roca_slate_online``)."""
        return self.algo == "roca_slate_online"

    def slate_params_of(self, ts: TrainState):
        """The SLATE params to encode with: the current ones of ``roca_slate_online``'s train
        state, else None (the frozen ``self.encoder``'s)."""
        return ts.extra["slate"] if self.slate_online else None

    def _slate_params(self, params=None):
        # Only the encoder part: all ``slate.encode`` reads. ``params`` None: the frozen
        # SLATE's, a constant of the program; else (online SLATE) those given, detached.
        params = self.encoder.params if params is None else params
        return jax.lax.stop_gradient({"params": {"encoder": params["params"]["encoder"]}})

    def fresh_slots(self, key, n: int, params=None) -> jax.Array:
        """SLATE's random slot initialisation ``mu + exp(log_sigma) * N(0, 1)``:
        ``[n, K, D]`` from ``key`` (``params``: SLATE's, default the frozen ones)."""
        p = self._slate_params(params)["params"]["encoder"]
        noise = jax.random.normal(key, (n, self.num_slots, self.slot_dim))
        return p["slot_mu"] + jnp.exp(p["slot_log_sigma"]) * noise

    def encode_frames(self, frames, init_slots, params=None, fresh=None) -> jax.Array:
        """Slots ``[n, K, D]`` of uint8 frames ``[n, H, W, 3]``, slot attention started from
        ``init_slots [n, K, D]`` (deterministic; ``params``: SLATE's, default the frozen
        ones; no gradient reaches them). ``fresh [n]`` (bool): the rows whose
        ``init_slots`` are :meth:`fresh_slots`, which run SLATE's full iteration count
        where ``slate_preinit_iterations`` sets another for pre-initialised rows."""
        c = self.encoder.config
        return jax.lax.stop_gradient(slate_lib.encode(
            self._slate_params(params), frames, None, init_slots, config=c, fresh=fresh))

    def observe(self, key, frames, prev_slots=None, reset=None, params=None) -> jax.Array:
        """Slots of ``frames [n, H, W, 3]`` with slot attention started from ``prev_slots
        [n, K, D]`` (slot pre-initialisation), except where ``reset [n]`` (bool) is True, and
        everywhere when ``prev_slots`` is None: there from :meth:`fresh_slots` of ``key``.
        ``params``: SLATE's (default the frozen ones)."""
        n = frames.shape[0]
        if prev_slots is None:
            init, reset = self.fresh_slots(key, n, params), jnp.ones(n, bool)
        elif reset is None:
            init = prev_slots
        else:
            fresh = self.fresh_slots(key, n, params)
            init = jnp.where(_rows(reset, fresh), fresh, prev_slots)
        return self.encode_frames(frames, init, params, fresh=reset)

    def first_slots(self, frames, fresh, done, otherwise, params=None) -> jax.Array:
        """``otherwise [n, K, D]`` with each row where ``done [n]`` replaced by the slots of
        that row of ``frames`` encoded from ``fresh`` (with SLATE's full iteration count).
        Only those rows are encoded, ``reset_encode_rows`` at a time, in a loop that runs
        ``ceil(sum(done) / reset_encode_rows)`` times: not at all in the many steps where no
        episode ends, so a training step encodes about ``num_envs`` frames, not twice that.
        (Under ``vmap`` over seeds it runs as often as the member with the most resets.)"""
        def encode(chunk, _):
            rows_frames, rows_fresh = chunk
            return self.encode_frames(rows_frames, rows_fresh, params,
                                      fresh=jnp.ones(rows_frames.shape[0], bool))

        return map_masked_rows(encode, (frames, fresh), done, otherwise,
                               self.config.reset_encode_rows)

    # ------------------------------------------------------------- acting
    def policy_params(self, ts: TrainState):
        """What :meth:`act` needs from a train state: the actor's params, with the online
        encoder's for the raw-pixel ALGOs (and the current SLATE's for
        ``roca_slate_online``, which :meth:`episodes` encodes with)."""
        if self.slate_online:
            return {"actor": ts.actor, "slate": ts.extra["slate"]}
        if self.algo == "sac_cnn":
            return {"actor": ts.actor, "encoder": ts.values["encoder"]}
        if self.algo == "roca_cswm":
            return {"actor": ts.actor, "encoder": ts.wm["encoder"], "batch_stats": ts.extra}
        return ts.actor

    def encode_pixels(self, policy_params, frames) -> jax.Array:
        """Raw-pixel ALGOs: the online encoder's (inference-mode) slots ``[..., K, D]`` of
        uint8 frames ``[..., H, W, 3]`` (``sac_cnn``: its features as one slot)."""
        p = jax.lax.stop_gradient(policy_params)
        if self.algo == "sac_cnn":
            return enc_lib.as_slot(self.pixel_encoder.apply(p["encoder"], frames))
        return enc_lib.cswm_encode(self.pixel_encoder, p["encoder"], p["batch_stats"], frames)

    def act(self, actor_params, slots, key, greedy=False):
        """Actions for slots ``[..., K, D]``: ``[...]`` int32 (discrete) or ``[..., A]``
        float32 in [-1, 1] (continuous). ``greedy``: the most probable action, or
        ``tanh(mean)``; a bool, or a bool array of the batch shape ``[...]`` choosing per row
        (for one batch of greedy and sampled episodes). ``actor_params``:
        :meth:`policy_params`; for the raw-pixel ALGOs ``slots`` are frames, encoded first."""
        if self.raw_pixels:
            slots = self.encode_pixels(actor_params, slots)
            actor_params = actor_params["actor"]
        elif self.slate_online:  # the slots are already the current SLATE's
            actor_params = actor_params["actor"]
        out = self.models.actor.apply(actor_params, slots)

        def best():
            return (jnp.argmax(out, axis=-1) if self.models.discrete
                    else deterministic_action(out[0]))

        def drawn():
            return (jax.random.categorical(key, out) if self.models.discrete
                    else sample_tanh_gaussian(*out, key)[0])

        if isinstance(greedy, bool):
            return best() if greedy else drawn()
        a, b = best(), drawn()
        rows = jnp.asarray(greedy, bool)
        return jnp.where(rows.reshape(rows.shape + (1,) * (a.ndim - rows.ndim)), a, b)

    def target_entropy(self, config):
        """``target_entropy_coef x log|A|`` (discrete) or ``target_entropy`` (continuous)."""
        if self.models.discrete:
            return config.target_entropy_coef * math.log(self.models.action_size)
        return config.target_entropy

    # ------------------------------------------------------------- update
    def update(self, ts: TrainState, buffer_state: BufferState, key, config) -> tuple:
        m, shared = self.models, self.config.shared_world_model
        k_sample, k_critic, k_actor, k_alpha, k_negatives = jax.random.split(key, 5)
        batch = _widen_observations(self.buffer.sample(buffer_state, k_sample))
        extra, slate_metrics = ts.extra, {}
        if self.slate_online:
            extra, batch, slate_metrics = self._slate_online_step(ts, batch, k_sample)
        elif isinstance(batch, FrameTransition):
            batch = batch.transition
        if self.direct_q:
            return self._update_direct_q(ts, batch, k_critic, k_actor, k_alpha, config)
        wm_loss_fn, critic_loss_fn, actor_loss_fn = world_model_loss, critic_loss, actor_loss
        if self.algo == "roca_sparse_srics":
            wm_loss_fn = sparse.srics_world_model_loss
            critic_loss_fn, actor_loss_fn = sparse.srics_critic_loss, sparse.srics_actor_loss
        if self.algo == "sac_wm_slate":
            # The monolithic world model predicts the pooled next state: pooled targets.
            batch = mlp_models.pool_batch(batch)

        if self.algo == "roca_cswm":
            # The encoder learns through the contrastive world-model loss only; the other
            # losses read its inference-mode slots of the frames, detached.
            wm_all, opt_wm, (wm_metrics, extra) = _adam_step(
                enc_lib.cswm_world_model_loss, ts.wm, ts.opt_wm, ts.extra, batch,
                k_negatives, self.pixel_encoder, m,
                config.beta_transition, config.beta_reward, config.beta_contrastive,
                config.cswm_margin)
            batch = enc_lib.cswm_slots_batch(self.pixel_encoder, wm_all, extra, batch)
            wm = {"transition": wm_all["transition"], "reward": wm_all["reward"]}
        else:
            if config.continue_model:
                wm_loss_fn = functools.partial(wm_loss_fn, beta_c=config.beta_continue)
            wm_all, opt_wm, wm_metrics = _adam_step(
                wm_loss_fn, ts.wm, ts.opt_wm, batch, m, config.beta_transition,
                config.beta_reward, shared)
            wm = wm_all

        critic_loss_fn = functools.partial(critic_loss_fn, entropy_backup=config.entropy_backup)
        values, opt_values, critic_metrics = _adam_step(
            critic_loss_fn, ts.values, ts.opt_values, ts.target_values, wm, ts.actor,
            ts.log_alpha, batch, k_critic, m, config.gamma, shared, ts.target_wm)
        actor, opt_actor, actor_metrics = _adam_step(
            actor_loss_fn, ts.actor, ts.opt_actor, values, wm, ts.log_alpha, batch, k_actor,
            m, config.gamma, shared)
        log_alpha, opt_alpha, alpha_metrics = self._temperature_step(ts, actor, batch,
                                                                     k_alpha, config)

        ts = ts.replace(
            wm=wm_all, values=values, actor=actor, log_alpha=log_alpha,
            target_values=polyak(ts.target_values, values, config.tau),
            target_wm=polyak(ts.target_wm, wm, config.tau) if not shared else ts.target_wm,
            opt_wm=opt_wm, opt_values=opt_values, opt_actor=opt_actor, opt_alpha=opt_alpha,
            updates=ts.updates + 1, extra=extra,
        )
        return ts, {**wm_metrics, **critic_metrics, **actor_metrics, **alpha_metrics,
                    **slate_metrics}

    def _slate_online_step(self, ts: TrainState, batch: FrameTransition, key):
        """``roca_slate_online``: one SLATE gradient step on ``batch.frames`` (the
        pre-training loss and optimizer, :func:`roca_jax.pretrain.slate_step`, with
        :attr:`online_slate`'s constant schedule), then the batch's slots recomputed with the
        updated SLATE: ``obs`` from the frames, slot attention started from the stored slots;
        ``next_obs`` from the next frames, started from those ``obs`` slots. Detached (no
        ROCA loss reaches SLATE). Returns ``(extra, transition, metrics)``; the metrics are
        the SLATE step's, prefixed ``slate_``."""
        params, opt_state, metrics = slate_step(
            ts.extra["slate"], ts.extra["opt_slate"], batch.frames,
            jax.random.fold_in(key, 2), self.online_slate, ts.updates)
        tr = batch.transition
        obs = self.encode_frames(batch.frames, tr.obs, params)
        next_obs = self.encode_frames(batch.next_frames, obs, params)
        extra = {"slate": params, "opt_slate": opt_state}
        return (extra, tr.replace(obs=obs, next_obs=next_obs),
                {f"slate_{k}": v for k, v in metrics.items()})

    def _temperature_step(self, ts: TrainState, actor, batch, key, config):
        """The SAC temperature's Adam step against the updated ``actor``:
        ``(log_alpha, opt_alpha, metrics)``."""
        return _adam_step(temperature_loss, ts.log_alpha, ts.opt_alpha, actor, batch, key,
                          self.models, self.target_entropy(config))

    def _update_direct_q(self, ts: TrainState, batch, k_critic, k_actor, k_alpha, config):
        """One update of a direct-Q ALGO (``DIRECT_Q_ALGOS``): both critics (with SAC-CNN's
        encoder, trained by this loss only), the actor, the temperature; Polyak targets of
        the critics (and of SAC-CNN's encoder, at the same ``tau``)."""
        m = self.models
        if self.algo == "sac_cnn":
            loss_fn = functools.partial(enc_lib.sac_cnn_critic_loss,
                                        entropy_backup=config.entropy_backup)
            values, opt_values, critic_metrics = _adam_step(
                loss_fn, ts.values, ts.opt_values, ts.target_values,
                ts.actor, ts.log_alpha, batch, k_critic, m, self.pixel_encoder, config.gamma)
        else:
            loss_fn = functools.partial(mlp_models.direct_critic_loss,
                                        entropy_backup=config.entropy_backup)
            values, opt_values, critic_metrics = _adam_step(
                loss_fn, ts.values, ts.opt_values, ts.target_values,
                ts.actor, ts.log_alpha, batch, k_critic, m, config.gamma)
        if self.algo == "sac_cnn":
            batch = enc_lib.encode_batch(self.pixel_encoder, values["encoder"], batch)
            q_params = values["q"]
        else:
            q_params = values

        actor, opt_actor, actor_metrics = _adam_step(
            mlp_models.direct_actor_loss, ts.actor, ts.opt_actor, q_params, ts.log_alpha,
            batch, k_actor, m)
        log_alpha, opt_alpha, alpha_metrics = self._temperature_step(ts, actor, batch,
                                                                     k_alpha, config)
        ts = ts.replace(
            values=values, actor=actor, log_alpha=log_alpha,
            target_values=polyak(ts.target_values, values, config.tau),
            opt_values=opt_values, opt_actor=opt_actor, opt_alpha=opt_alpha,
            updates=ts.updates + 1,
        )
        return ts, {**critic_metrics, **actor_metrics, **alpha_metrics}

    # --------------------------------------------------------- env stepping
    def _action_for_storage(self, actions):
        return actions.astype(jnp.int32 if self.models.discrete else jnp.float32)

    def env_step(self, runner: RunnerState, actions, key):
        """Step every environment, encode, store the transitions. Returns ``(runner,
        episode)``; ``episode`` holds the counts of finished episodes (``episodes``), their
        returns (``return_sum``) and successes (``success_sum``), and ``done [num_envs]``."""
        n = self.config.num_envs
        slate = self.slate_params_of(runner.train)
        if self.pixels:
            key, k_fresh = jax.random.split(key)
        step = jax.vmap(self.env.step, in_axes=(0, 0, 0, None))
        obs, env_state, reward, terminated, truncated, info = step(
            jax.random.split(key, n), runner.env_state, actions, self.env_params
        )
        done = info["done"]
        if self.pixels:
            # The finished step's frames from the slots of t; where an episode ended and a
            # new one began, its first frame from fresh slots (elsewhere that frame is the
            # finished step's, and its slots the same).
            final_slots = self.encode_frames(info["final_observation"], runner.slots, slate)
            slots = self.first_slots(obs, self.fresh_slots(k_fresh, n, slate), done,
                                     final_slots, slate)
        elif self.raw_pixels:  # the frames are the observations
            final_slots, slots = info["final_observation"], obs
        else:
            final_slots = self.state_slots(info["final_state"])
            slots = self.state_slots(env_state)
        transition = Transition(
            obs=runner.slots,
            action=self._action_for_storage(actions),
            reward=reward,
            next_obs=final_slots,
            terminated=(terminated if self.config.bootstrap_truncation
                        else terminated | truncated).astype(jnp.float32),
        )
        if self.config.store_frames:
            transition = FrameTransition(transition, runner.frames, info["final_observation"])
        buffer = self.buffer.add(runner.buffer, transition)
        runner = runner.replace(env_state=env_state, buffer=buffer, slots=slots,
                                env_steps=runner.env_steps + n,
                                frames=obs if self.config.store_frames else None)
        success = info.get("is_success", jnp.zeros_like(done))
        episode = {
            "episodes": jnp.sum(done),
            "return_sum": jnp.sum(jnp.where(done, info["episode_return"], 0.0)),
            "success_sum": jnp.sum(done & success),
            "done": done,
        }
        return runner, episode

    # ----------------------------------------------------------------- init
    def init_train_state(self, key, config: TrainConfig) -> TrainState:
        """Networks, targets (copies of the online networks) and the four optimizers."""
        example = jnp.zeros((1, self.num_slots, self.slot_dim))
        frames = jnp.zeros((1, *self.frame_shape), jnp.uint8)
        extra = None
        if self.algo == "sac_cnn":
            values, actor = enc_lib.init_sac_cnn_params(self.models, self.pixel_encoder, key,
                                                        frames)
            wm = {}
        elif self.direct_q:
            values, actor = mlp_models.init_q_params(self.models, key, example)
            wm = {}
        elif self.algo == "roca_cswm":
            wm, extra, values, actor = enc_lib.init_cswm_params(self.pixel_encoder,
                                                                self.models, key, frames)
        else:
            wm, values, actor = init_params(self.models, key, example,
                                            self.config.shared_world_model)
        if self.slate_online:  # from the frozen checkpoint, a fresh optimizer
            slate = jax.tree.map(jnp.asarray, self.encoder.params)
            extra = {"slate": slate, "opt_slate": make_optimizer(self.online_slate).init(slate)}
        log_alpha = jnp.log(jnp.asarray(config.init_alpha, jnp.float32))
        return TrainState(extra=extra,
            wm=wm, values=values, target_values=values, target_wm=wm, actor=actor,
            log_alpha=log_alpha,
            opt_wm=_adam(config.lr_world_model).init(wm),
            opt_values=_adam(config.lr_value).init(values),
            opt_actor=_adam(config.lr_actor).init(actor),
            opt_alpha=_adam(config.lr_alpha).init(log_alpha),
            updates=jnp.zeros((), jnp.int32),
        )

    def example_transition(self, slots, frames=None):
        """One replay row of the right shapes and dtypes (what the buffer is built from)."""
        if self.models.discrete:
            action = jnp.zeros((), jnp.int32)
        else:
            action = jnp.zeros((self.models.action_size,), jnp.float32)
        obs = slots[0]
        if jnp.issubdtype(obs.dtype, jnp.floating):
            obs = obs.astype(self.config.replay_dtype)
        tr = Transition(obs=obs, action=action, reward=jnp.zeros(()), next_obs=obs,
                        terminated=jnp.zeros(()))
        if self.config.store_frames:
            tr = FrameTransition(tr, frames[0], frames[0])
        return tr

    def start(self, key, config: TrainConfig) -> tuple[RunnerState, jax.Array]:
        """Networks, optimizers, an empty buffer, freshly reset environments and their first
        slots: ``(runner, prefill_key)``, what :meth:`init` prefills from."""
        c = self.config
        k_params, k_env, k_prefill, k_slots, key = jax.random.split(key, 5)
        ts = self.init_train_state(k_params, config)
        obs, env_state = jax.vmap(self.env.reset, in_axes=(0, None))(
            jax.random.split(k_env, c.num_envs), self.env_params
        )
        if self.pixels:
            slots = self.observe(k_slots, obs, params=self.slate_params_of(ts))
        elif self.raw_pixels:
            slots = obs
        else:
            slots = self.state_slots(env_state)
        runner = RunnerState(
            train=ts, env_state=env_state,
            buffer=self.buffer.init(self.example_transition(slots, obs)), slots=slots,
            key=key, env_steps=jnp.zeros((), jnp.int32),
            frames=obs if c.store_frames else None,
        )
        return runner, k_prefill

    def prefill(self, runner: RunnerState, key) -> RunnerState:
        """``prefill_iters`` vectorised steps of the uniform random policy into the buffer."""
        c = self.config
        space = self.env.action_space(self.env_params)

        def body(runner, k):
            k_act, k_step = jax.random.split(k)
            actions = jax.vmap(space.sample)(jax.random.split(k_act, c.num_envs))
            runner, _ = self.env_step(runner, actions, k_step)
            return runner, None

        runner, _ = jax.lax.scan(body, runner, jax.random.split(key, c.prefill_iters))
        return runner

    def init(self, key, config: TrainConfig) -> RunnerState:
        """:meth:`start`, then :meth:`prefill`: the state training begins from."""
        return self.prefill(*self.start(key, config))

    # ----------------------------------------------------------- training
    def episodes(self, actor_params, key, num_episodes: int, greedy, env_params=None,
                 discount=None, step_stats=None):
        """``num_episodes`` parallel episodes of the policy (per-episode ``return``,
        ``length``, ``success``), observed as in training: ground-truth vectors, or SLATE
        slots pre-initialised step to step from fresh slots at the start. ``greedy``: a bool
        for all episodes, or a bool array ``[num_episodes]`` per episode (see :meth:`act`)."""
        env_params = self.env_params if env_params is None else env_params
        steps = int(self.env_params.max_steps)
        if self.raw_pixels:
            def frames(k, obs, state, prev):
                del k, state, prev
                return obs

            def act_frames(k, obs):
                return self.act(actor_params, obs, k, greedy=greedy)

            return run_encoded_episodes(self.env, env_params, frames, act_frames, key,
                                        num_episodes, steps, discount, step_stats)
        if not self.pixels:
            features = jax.vmap(self.env.object_features, in_axes=(0, None))

            def vectors(k, obs, state, prev):
                del k, obs, prev
                return features(state, env_params)

            def act_vectors(k, z):
                return self.act(actor_params, z, k, greedy=greedy)

            return run_encoded_episodes(self.env, env_params, vectors, act_vectors, key,
                                        num_episodes, steps, discount, step_stats)

        slate = actor_params["slate"] if self.slate_online else None

        def observe(k, obs, state, prev):
            del state
            return self.observe(k, obs, prev, params=slate)

        def act(k, slots):
            return self.act(actor_params, slots, k, greedy=greedy)

        return run_encoded_episodes(self.env, env_params, observe, act, key, num_episodes,
                                    steps, discount, step_stats)

    def evaluate(self, actor_params, key, critic=None):
        """``eval_episodes`` episodes with the greedy policy (the actor's most probable action,
        or ``tanh(mean)``: the headline ``eval_return`` and ``eval_success``) and as many with
        actions sampled from the policy (``eval_return_sampled``): a deterministic policy in a
        deterministic task can repeat a blocked move for a whole episode, which the sampled
        one escapes. Object Reaching also plays ``unseen_eval_episodes`` greedy episodes with
        distractor colours never seen in training (``eval_success_unseen``). ``eval_steps``:
        the sequential steps the greedy and the sampled episodes took: they play side by side
        in one batch of ``2 x eval_episodes`` environments (one encoder call per step for
        both), which stops when its longest episode ends. ``eval_timeout``: the share of the
        greedy episodes that no terminal step ended (they ran to the time limit); on Object
        Reaching a failure is either that or a distractor touched.

        ``critic``: ``(wm, values)`` of a train state, for ALGOs whose critic is ROCA's
        ``Q = R + gamma V(z + dz)`` on slots or object vectors: then also ``eval_q_start``,
        the critics' min Q of the greedy action at the greedy episodes' first observations,
        beside ``eval_discounted_return``, those episodes' ``sum_t gamma^t r_t``. Q is a soft
        value (it counts the entropy bonus the policy expects), so it may exceed the greedy
        return by up to about ``alpha H / (1 - gamma)``; a gap beyond that is the critic
        overestimating. With it, how the critic ranks other actions there
        (:func:`q_action_spread`): ``eval_q_spread``, the range of min Q over every action
        (discrete) or ``Q_CANDIDATES`` uniform random ones (continuous), and
        ``eval_q_greedy_gap``, how far the best of them is above the greedy action's Q. A
        spread near 0 is a critic that barely tells actions apart; a gap near 0 is an actor
        at the critic's optimum. And the world model's errors on the greedy episodes' own
        transitions, per step, in the units of ``transition_loss``, ``reward_loss`` and
        ``transition_copy_loss`` on replayed ones (:func:`world_model_errors`):
        ``eval_transition_error``, ``eval_reward_error`` and ``eval_transition_copy_error``.
        An error far above the replayed loss is a model that is wrong where the actor now
        steers, which the critic then cannot see."""
        k_both, k_unseen = jax.random.split(key)
        n = self.config.eval_episodes
        q_start = critic is not None and self.algo in GNN_ALGOS and not self.raw_pixels
        step_stats = None
        if q_start:
            def step_stats(z, action, reward, next_z):
                return world_model_errors(self.models, critic[0], z,
                                          action_vector(self.models, action), reward, next_z,
                                          self.config.shared_world_model)
        both = self.episodes(actor_params, k_both, 2 * n, jnp.arange(2 * n) < n,
                             discount=self.config.gamma if q_start else None,
                             step_stats=step_stats)
        ret, success = both["return"], both["success"]  # the first n greedy, then sampled
        metrics = {"eval_return": ret[:n].mean(), "eval_return_std": ret[:n].std(),
                   "eval_success": success[:n].mean(),
                   "eval_return_sampled": ret[n:].mean(),
                   "eval_success_sampled": success[n:].mean(),
                   "eval_timeout": both["timed_out"][:n].mean(),
                   "eval_steps": both["steps"]}
        if q_start:
            wm, values = critic
            z = both["first"][:n]
            action = self.act(actor_params, z, None, greedy=True)
            q = double_q_values(self.models, wm, values, z, action_vector(self.models, action),
                                self.config.gamma, self.config.shared_world_model)
            metrics["eval_q_start"] = jnp.min(q, axis=0).mean()
            # Its own key, folded from the evaluation's: the episodes' keys stay as they were.
            candidates = self.candidate_actions(jax.random.fold_in(key, 1), n)
            q_all = double_q_values(self.models, wm, values, z[:, None], candidates,
                                    self.config.gamma, self.config.shared_world_model)
            metrics.update(q_action_spread(jnp.min(q, axis=0), jnp.min(q_all, axis=0)))
            metrics["eval_discounted_return"] = both["discounted_return"][:n].mean()
            # Per step of the greedy episodes, in the units of the replayed world-model losses.
            steps = jnp.maximum(jnp.sum(both["length"][:n]), 1)
            for name, total in both["stats"].items():
                metrics[f"eval_{name}_error"] = jnp.sum(total[:n]) / steps
        params = unseen_colour_params(self.env_params, self.config.unseen_eval_episodes)
        if params is not None:
            far = self.episodes(actor_params, k_unseen, self.config.unseen_eval_episodes, True,
                                params)
            metrics.update(eval_return_unseen=far["return"].mean(),
                           eval_success_unseen=far["success"].mean())
        return metrics

    def candidate_actions(self, key: jax.Array, n: int) -> jax.Array:
        """GNN action inputs ``[n, M, A]`` to rank at ``n`` states: every one-hot action
        (discrete, ``M = A``) or ``Q_CANDIDATES`` uniform draws from ``[-1, 1]^A``."""
        size = self.models.action_size
        if self.models.discrete:
            return jnp.broadcast_to(jnp.eye(size), (n, size, size))
        return jax.random.uniform(key, (n, Q_CANDIDATES, size), minval=-1.0, maxval=1.0)

    def train_step(self, runner: RunnerState, config: TrainConfig):
        """One step of training: act on the current slots, step every environment, encode,
        store, then ``updates_per_step`` updates. Returns ``(runner, (update metrics averaged
        over the updates, episode counts))``."""
        key, k_act, k_step, k_upd = jax.random.split(runner.key, 4)
        actions = self.act(self.policy_params(runner.train), runner.slots, k_act)
        runner, episode = self.env_step(runner.replace(key=key), actions, k_step)
        episode = {k: v for k, v in episode.items() if k != "done"}

        def one_update(ts, k):
            return self.update(ts, runner.buffer, k, config)

        ts, metrics = jax.lax.scan(one_update, runner.train,
                                   jax.random.split(k_upd, self.config.updates_per_step))
        metrics = jax.tree.map(jnp.mean, metrics)
        return runner.replace(train=ts), (metrics, episode)

    def run_chunk(self, runner: RunnerState, config: TrainConfig):
        c = self.config
        runner, (metrics, episode) = jax.lax.scan(
            lambda r, _: self.train_step(r, config), runner, None, c.iters_per_eval)
        key, k_eval = jax.random.split(runner.key)
        runner = runner.replace(key=key)
        out = jax.tree.map(jnp.mean, metrics)
        episodes = jnp.sum(episode["episodes"])
        out["train_return"] = jnp.sum(episode["return_sum"]) / jnp.maximum(episodes, 1)
        out["train_success"] = jnp.sum(episode["success_sum"]) / jnp.maximum(episodes, 1)
        out["train_episodes"] = episodes
        out.update(self.evaluate(self.policy_params(runner.train), k_eval,
                                 critic=(runner.train.wm, runner.train.values)))
        out["env_steps"] = runner.env_steps
        out["updates"] = runner.train.updates
        return runner, out

    def train(self, key, config: TrainConfig):
        runner = self.init(key, config)

        def chunk(runner, _):
            return self.run_chunk(runner, config)

        return jax.lax.scan(chunk, runner, None, self.config.num_evals)


def _discrete(env) -> bool:
    return hasattr(env, "num_actions")


def prepare(config: TrainConfig, env=None) -> tuple[TrainConfig, Any, Any]:
    """``(config, env, env_params)``: the task resolved and built (or ``env``, an ``(env,
    params)`` pair, used instead) and the config validated against it -- everything
    :func:`make_train` checks before it needs a SLATE encoder. Raises ``ValueError`` naming
    the bad value (and the allowed ones)."""
    name = envs.resolve_name(config.task)
    config = config.replace(task=name).validate()  # before building anything
    env, env_params = envs.make(name) if env is None else env
    if config.algo == "roca_no_tuning" and not _discrete(env):
        raise ValueError(f"algo='roca_no_tuning' sets the discrete target entropy (0.98 x "
                         f"log|A|); task {name!r} has continuous actions, where it would be "
                         f"plain ROCA (set target_entropy instead)")
    if config.obs_mode in ("slots", "pixels"):
        space = env.observation_space(env_params)
        if len(space.shape) != 3 or space.shape[-1] != 3 or space.dtype != jnp.uint8:
            raise ValueError(f"obs_mode={config.obs_mode!r} needs uint8 [H, W, 3] "
                             f"observations; task {name!r} observes {space.dtype} "
                             f"{space.shape}")
    return config, env, env_params


def make_algo_models(config: TrainConfig, discrete: bool, action_size: int):
    """The networks of ``config.algo``: ROCA's GNN models (with the action switches), the
    sparse GNN models, or the ablations' MLP / direct-Q models."""
    dtype = jnp.bfloat16 if config.compute_dtype == "bfloat16" else None
    algo = config.algo
    gnn = dict(hidden=config.hidden, num_layers=config.num_layers,
               embed_dim=config.embed_dim, head_hidden=config.head_hidden,
               action_in_edges=config.action_in_edges, action_in_nodes=config.action_in_nodes,
               dtype=dtype)
    mlp = dict(hidden=config.hidden, num_layers=config.num_layers, dtype=dtype)
    if algo in GNN_ALGOS:
        return make_models(discrete, action_size, continue_model=config.continue_model, **gnn)
    if algo in ("roca_sparse_gnn", "roca_sparse_srics"):
        return sparse.make_sparse_models(discrete, action_size,
                                         sparsity=algo.removeprefix("roca_sparse_"), **gnn)
    if algo == "sac_wm_slate":
        return mlp_models.make_sac_wm_slate_models(discrete, action_size, **mlp)
    if algo in ("sac_slate", "sac_cnn"):
        return mlp_models.make_sac_slate_models(discrete, action_size, **mlp)
    if algo == "sac_gnn_slate":
        return mlp_models.make_sac_gnn_slate_models(discrete, action_size, **gnn)
    if algo == "ocrl":
        raise ValueError("algo='ocrl' is PPO, not a configuration of this SAC trainer: run "
                         "it with `python -m roca_jax.train --algo ocrl` (roca_jax.ppo)")
    raise ValueError(f"algo={algo!r} has no models in the trainer")


def with_frozen_encoder_settings(encoder, config):
    """``encoder`` (a :class:`roca_jax.slate.SlateEncoder`) with the training config's
    settings of the frozen SLATE (``slate_preinit_iterations``, ``slate_conv_dtype``), where
    they are set; the checkpoint's own otherwise."""
    settings = {name: value for name, value in (
        ("preinit_iterations", config.slate_preinit_iterations),
        ("conv_dtype", config.slate_conv_dtype)) if value}
    if not settings:
        return encoder
    return dataclasses.replace(encoder, config=encoder.config.replace(**settings))


def make_train(config: TrainConfig, *, encoder: slate_lib.SlateEncoder | None = None,
               env=None) -> Trainer:
    """Build the environment and networks for ``config`` (validated first, before any
    compilation) and return the :class:`Trainer` with its pure functions.

    ``encoder``: the frozen SLATE of ``obs_mode="slots"``; default: the pre-trained one found
    by task name (``SlateEncoder.from_task``; ``FileNotFoundError`` when none exists -- the
    command line pre-trains one then). Its sizes must match ``config.num_slots`` and
    ``config.slot_size`` where those are non-zero. ``env``: an ``(env, params)`` pair to use
    instead of ``envs.make(config.task)`` (e.g. smaller renders in tests)."""
    config, env, env_params = prepare(config, env)
    discrete = _discrete(env)
    if discrete:
        action_size = env.num_actions
    else:
        (action_size,) = env.action_space(env_params).shape
    models = make_algo_models(config, discrete, action_size)
    pixel_encoder, frame_shape, online_slate = None, (), None
    if config.obs_mode == "slots":
        if encoder is None:
            encoder = slate_lib.SlateEncoder.from_task(config.task, config.slate_preset)
        encoder = with_frozen_encoder_settings(encoder, config)
        for field, have in (("num_slots", encoder.num_slots), ("slot_size", encoder.slot_dim)):
            want = getattr(config, field)
            if want and want != have:
                raise ValueError(
                    f"the SLATE encoder has {field}={have} but the config expects {want} (its "
                    f"preset's sizes for {config.task}); pre-train a matching SLATE "
                    f"(`make pretrain TASK={config.task} PRESET={config.slate_preset}`) or "
                    f"accept the checkpoint's sizes with --set {field}=0")
        num_slots, slot_dim = encoder.num_slots, encoder.slot_dim
        if config.algo == "roca_slate_online":
            missing = sorted({"dvae", "encoder", "slot_proj", "decoder"}
                             - set(encoder.params.get("params", {})))
            if missing:
                raise ValueError(f"algo='roca_slate_online' trains the whole SLATE on; the "
                                 f"encoder's params lack {missing} (give a full checkpoint)")
            online_slate = slate_online_config(encoder.config)
    elif config.obs_mode == "pixels":
        encoder = None
        frame_shape = tuple(env.observation_space(env_params).shape)
        if config.algo == "sac_cnn":
            if min(frame_shape[:2]) < 36:
                raise ValueError(f"sac_cnn's DQN encoder needs frames of at least 36x36; "
                                 f"{config.task} renders {frame_shape}")
            pixel_encoder = enc_lib.DQNEncoder(features=config.embed_dim)
            num_slots, slot_dim = 1, config.embed_dim
        else:  # roca_cswm: K object slots (the config's, else one per object) of size D
            _, example_state = env.reset(jax.random.key(0), env_params)
            objects = jax.eval_shape(env.object_features, example_state, env_params).shape[0]
            num_slots = config.num_slots or objects
            slot_dim = config.slot_size or 64
            pixel_encoder = enc_lib.CSWMEncoder(num_slots=num_slots, slot_dim=slot_dim)
    else:
        encoder = None
        _, example_state = env.reset(jax.random.key(0), env_params)
        features = jax.eval_shape(env.object_features, example_state, env_params)
        num_slots, slot_dim = features.shape
    return Trainer(
        config=config, env=env, env_params=env_params, models=models,
        buffer=ReplayBuffer(config.buffer_size, config.batch_size),
        num_slots=num_slots, slot_dim=slot_dim, encoder=encoder,
        pixel_encoder=pixel_encoder, frame_shape=frame_shape, online_slate=online_slate,
    )
