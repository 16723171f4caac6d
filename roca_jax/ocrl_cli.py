"""``python -m roca_jax.train --algo ocrl``: the OCRL baseline (PPO over frozen slots,
:mod:`roca_jax.ppo`) with the run folder of the SAC trainer.

The PPO loop (``make_ppo_train``'s ``init`` and ``update``) runs in compiled chunks of
``updates_per_eval`` PPO iterations, seeds vmapped; after each chunk a greedy evaluation
(``eval_episodes`` episodes of the most probable action, or the clipped mean) and a sampled one,
then a row per seed in ``metrics.jsonl``, an orbax checkpoint (``--resume`` continues from the
newest) and at the end ``eval_curve.png``, as :mod:`roca_jax.train` writes them.

Sizes from the :class:`roca_jax.config.TrainConfig`: ``total_steps``, ``eval_every``
(iterations between evaluations = ``max(1, eval_every // (num_envs * num_steps))``),
``eval_episodes``. The rollout is :class:`roca_jax.ppo.PPOConfig`'s ``num_envs`` x
``num_steps`` (default the authors' 4 x 2,048), not the SAC preset's ``num_envs``: a
``--set num_envs`` is refused, ``--ppo-set num_envs`` changes it. The run takes whole
evaluation intervals until it has covered ``total_steps`` (PPO iterations = that many
intervals; rounded up, as the SAC trainer rounds, so a run is never shorter than asked).
``--time-limit`` stops it after a checkpointed evaluation, as it stops the SAC trainer; the
PPO hyperparameters are :class:`roca_jax.ppo.PPOConfig`'s (``--ppo-set FIELD=VALUE``). The
observations: ``--obs state`` ground-truth object vectors, ``--obs slots`` the frozen SLATE
(a fresh slot initialisation per frame).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from roca_jax import ppo
from roca_jax.checkpoint import Checkpointer, save_policy
from roca_jax.cli import host_cpu, parse_overrides
from roca_jax.evaluation import run_encoded_episodes, unseen_colour_params
from roca_jax.run_log import RunLog, plot_curve


def make_ppo_config(config, overrides: dict) -> ppo.PPOConfig:
    """The run's PPO config: :class:`ppo.PPOConfig`'s defaults with ``overrides``, and
    ``num_updates`` from ``config.total_steps`` (whole evaluation intervals)."""
    fields = {f.name for f in dataclasses.fields(ppo.PPOConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown PPOConfig fields {unknown}; known: {sorted(fields)}")
    base = dataclasses.replace(ppo.PPOConfig(), **overrides)
    per_update = base.num_envs * base.num_steps
    if config.total_steps < per_update:
        raise ValueError(f"total_steps={config.total_steps} is less than one PPO rollout "
                         f"(num_envs x num_steps = {per_update})")
    per_eval = _updates_per_eval(config, base)
    num_evals = -(-config.total_steps // (per_eval * per_update))
    return dataclasses.replace(base, num_updates=num_evals * per_eval).validate()


def _updates_per_eval(config, ppo_config) -> int:
    return max(1, config.eval_every // (ppo_config.num_envs * ppo_config.num_steps))


def saved_ppo_fields(saved: dict) -> dict:
    """The PPO fields a saved run was built with: every resolved field but the derived
    ``num_updates`` (so that a later change of :class:`ppo.PPOConfig`'s defaults does not
    change a run being resumed or replayed); runs saved before the resolved fields were
    written give their overrides."""
    resolved = saved.get("ppo_config_resolved")
    if resolved is None:
        return dict(saved.get("ppo_config", {}))
    return {k: v for k, v in resolved.items() if k != "num_updates"}


def schedule(config, ppo_config) -> tuple[int, int]:
    """``(updates_per_eval, num_evals)``: ``num_updates`` is a whole number of them."""
    per_eval = _updates_per_eval(config, ppo_config)
    return per_eval, ppo_config.num_updates // per_eval


def make_evaluate(env, env_params, config, model, encode_fn):
    """``evaluate(params, key) -> metrics``: ``eval_episodes`` greedy episodes (the most
    probable action, or the clipped mean) and as many with sampled actions, encoded frame by
    frame, for one member's PPO parameters; the figures the training loop logs. Object
    Reaching also plays ``unseen_eval_episodes`` greedy episodes with distractor colours
    never seen in training (``eval_success_unseen``), as the SAC trainer does."""
    space = env.action_space(env_params)

    unseen_params = unseen_colour_params(env_params, config.unseen_eval_episodes)

    def episodes(params, key, greedy, count, params_env=env_params):
        def observe(k, obs, state, prev):
            del prev
            return encode_fn(obs, state, k)

        def act(k, slots):
            if greedy:
                return ppo.greedy_action(model, params, slots, space)
            policy, _ = model.apply(params, slots)
            action = ppo._sample(policy, k, model.discrete)
            return action if model.discrete else jnp.clip(action, space.low, space.high)

        return run_encoded_episodes(env, params_env, observe, act, key, count,
                                    int(env_params.max_steps))

    def evaluate(params, key):
        k_greedy, k_sampled = jax.random.split(key)
        greedy = episodes(params, k_greedy, True, config.eval_episodes)
        sampled = episodes(params, k_sampled, False, config.eval_episodes)
        metrics = dict(eval_return=greedy["return"].mean(),
                       eval_return_std=greedy["return"].std(),
                       eval_success=greedy["success"].mean(),
                       eval_return_sampled=sampled["return"].mean(),
                       eval_success_sampled=sampled["success"].mean(),
                       eval_timeout=greedy["timed_out"].mean())
        if unseen_params is not None:
            # Its own key, folded from the evaluation's, so that the greedy and sampled
            # episodes keep the keys they had before this evaluation existed.
            far = episodes(params, jax.random.fold_in(key, 2), True,
                           config.unseen_eval_episodes, unseen_params)
            metrics.update(eval_return_unseen=far["return"].mean(),
                           eval_success_unseen=far["success"].mean())
        return metrics

    return evaluate


def encoder_fn(config, env, env_params, slate_dir):
    """The PPO observation encoder: the frozen SLATE of ``slate_dir`` for ``obs_mode=slots``,
    else the ground-truth object vectors."""
    if config.obs_mode == "slots":
        from roca_jax.slate import SlateEncoder
        from roca_jax.trainer import with_frozen_encoder_settings

        # slate_conv_dtype applies as for ROCA; slate_preinit_iterations has nothing to act
        # on, since every frame starts from fresh random slots.
        return ppo.slate_encoder(with_frozen_encoder_settings(
            SlateEncoder.from_run_dir(slate_dir), config))
    return ppo.state_encoder(env, env_params)


def run(args, config, env, env_params, num_seeds, first_seed, slate_dir, run_dir, error,
        saved=None, t_start=None):
    """Train OCRL into ``run_dir`` (checked by :func:`roca_jax.train.main`); returns its
    summary dict. ``t_start``: when the command started (``--time-limit`` counts from it;
    default: now)."""
    from roca_jax.train import (
        final_figures,
        final_successes,
        find_or_pretrain_slate,
        random_policy_return,
        success_line,
    )

    t_start = time.perf_counter() if t_start is None else t_start
    overrides = parse_overrides(args.ppo_set, error)
    if not saved and "num_envs" in parse_overrides(args.set, error):
        error("--algo ocrl takes its rollout from the PPO config: use --ppo-set num_envs=N "
              f"(default {ppo.PPOConfig().num_envs}), not --set num_envs")
    if saved:
        differ = {k: v for k, v in overrides.items() if saved["ppo_config"].get(k) != v}
        if differ:
            error(f"--resume continues the run with its saved PPO config; --ppo-set "
                  f"{', '.join(f'{k}={v}' for k, v in differ.items())} differs from it "
                  f"({saved['ppo_config']}). Drop it, or start a new run in another --run-dir")
        fields, overrides = saved_ppo_fields(saved), saved["ppo_config"]
    else:
        fields = overrides
    ppo_config = make_ppo_config(config, fields)
    if config.obs_mode == "slots" and slate_dir is None:
        slate_dir = find_or_pretrain_slate(config, args.slate_set)
    encode_fn = encoder_fn(config, env, env_params, slate_dir)
    train = ppo.make_ppo_train(env, env_params, ppo_config, encode_fn)
    init, update = train.functions()
    evaluate = make_evaluate(env, env_params, config, train.model, encode_fn)
    per_eval, num_evals = schedule(config, ppo_config)

    def chunk(runner):
        runner, metrics = jax.lax.scan(update, runner, None, per_eval)
        out = {k: jnp.mean(v) for k, v in metrics.items()
               if k not in ("episode_return_sum", "episodes", "env_steps")}
        episodes_done = jnp.sum(metrics["episodes"])
        out["train_return"] = jnp.sum(metrics["episode_return_sum"]) / jnp.maximum(
            episodes_done, 1)
        out["train_episodes"] = episodes_done
        out.update(evaluate(runner.params, jax.random.fold_in(runner.key, 1)),
                   env_steps=runner.env_steps)
        return runner, out

    os.makedirs(run_dir, exist_ok=True)
    seeds = [first_seed + s for s in range(num_seeds)]
    keys = jax.vmap(jax.random.key)(jnp.asarray(seeds))
    ckpt = Checkpointer(os.path.join(run_dir, "checkpoints"))
    log = RunLog(run_dir, num_seeds, [dict(seed=s) for s in seeds])
    t0 = time.perf_counter()
    runner = jax.jit(jax.vmap(init))(keys)
    start = 0
    if args.resume:
        step = ckpt.latest_step()
        if step is None:
            error(f"no checkpoint in {ckpt.directory} to resume from")
        runner = ckpt.restore(runner, step)
        start = step
        log.truncate(step)
        print(f"restored checkpoint after evaluation {step} of {num_evals}")
    else:
        with open(os.path.join(run_dir, "config.json"), "w") as f:
            json.dump({"config": json.loads(config.to_json()), "ppo_config": overrides,
                       "ppo_config_resolved": {f.name: getattr(ppo_config, f.name)
                                               for f in dataclasses.fields(ppo_config)},
                       "seeds": num_seeds, "first_seed": first_seed, "sweep": {},
                       "slate_run_dir": None if slate_dir is None else os.path.abspath(
                           slate_dir),
                       "device": jax.devices()[0].device_kind, "host_cpu": host_cpu()},
                      f, indent=2)
        log.truncate(-1)
    print(f"OCRL (PPO) on {config.task}: {num_seeds} seed(s), {ppo_config.num_updates} PPO "
          f"iterations of {ppo_config.num_envs} envs x {ppo_config.num_steps} steps, an "
          f"evaluation every {per_eval}; init {time.perf_counter() - t0:.1f}s; run folder "
          f"{run_dir}")
    step_chunk = jax.jit(jax.vmap(chunk))
    stop = num_evals if args.stop_after is None else min(num_evals, start + args.stop_after)
    for i in range(start, stop):
        runner, metrics = step_chunk(runner)
        metrics = jax.tree.map(np.asarray, metrics)
        metrics["updates"] = np.full(num_seeds, (i + 1) * per_eval)
        bad = [k for k, v in metrics.items() if not np.isfinite(v).all()]
        if bad:
            error(f"non-finite {', '.join(bad)} at evaluation {i + 1}")
        log.write(i + 1, metrics)
        ckpt.save(i + 1, runner)
        if args.time_limit is not None and time.perf_counter() - t_start > args.time_limit:
            stop = i + 1  # checkpointed; --resume continues
        ret = metrics["eval_return"]
        print(f"    {int(metrics['env_steps'][0]):>9,} steps  eval return {ret.mean():+.3f} "
              f"+- {ret.std():.3f}  train return {metrics['train_return'].mean():+.3f}",
              flush=True)
        if i + 1 == stop:
            break
    log.close()
    if stop < num_evals:
        print(f"stopped after evaluation {stop} of {num_evals}; continue with --resume "
              f"--run-dir {run_dir}")
        return {"run_dir": run_dir, "stopped_at": stop}
    # The members' PPO parameters alone, for roca_jax.evaluate (as the SAC trainer's policy/).
    save_policy(run_dir, num_evals, runner.params)
    baseline = random_policy_return(env, env_params)
    rows = log.rows()
    plot_curve(rows, os.path.join(run_dir, "eval_curve.png"),
               f"OCRL ({config.obs_mode}) {config.task} ({num_seeds} seeds)", baseline)
    last = [r for r in rows if r["chunk"] == num_evals]
    final = np.array([r["eval_return"] for r in last])
    summary = {"task": config.task, "obs_mode": config.obs_mode, "algo": "ocrl",
               "final_eval_return_mean": float(final.mean()),
               "final_eval_return_std": float(final.std()),
               "random_policy_return": baseline, "run_dir": run_dir}
    summary.update(final_figures(final_successes(last)))
    print(f"final evaluation return {final.mean():+.3f} +- {final.std():.3f} over "
          f"{num_seeds} seed(s); uniform random policy {baseline:+.3f}")
    if "final_eval_success_mean" in summary:
        print(success_line(summary, config))
    return summary
