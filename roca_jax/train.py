"""``python -m roca_jax.train``: train ROCA on a task, several seeds vmapped in one program.

The run folder (``--run-dir``, default ``runs/<task>-<preset>-<obs>-s<seeds>``) receives
``config.json``, ``metrics.jsonl`` (one line per evaluation and seed), TensorBoard event files
under ``tb/``, orbax checkpoints under ``checkpoints/`` (after every evaluation, the newest two
kept) and ``eval_curve.png``. ``--resume`` continues a run from its newest checkpoint with the
run's saved config and gives the same numbers as a run that was never interrupted.

Evaluation: every ``eval_every`` environment steps, ``eval_episodes`` episodes with the
greedy policy (the actor's most probable action), per seed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs
from roca_jax.checkpoint import Checkpointer
from roca_jax.config import PRESETS, TrainConfig, make_config, stack_configs
from roca_jax.evaluation import run_episodes, uniform_random_policy
from roca_jax.run_log import RunLog, plot_curve
from roca_jax.trainer import make_train

LOSS_METRICS = ("critic_loss", "actor_loss", "transition_loss", "reward_loss",
                "temperature_loss")


def _parse_value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_args(argv=None):
    parser = argparse.ArgumentParser(prog="python -m roca_jax.train", description=__doc__)
    parser.add_argument("--task", default="navigation5x5",
                        help="task name, case and '_' ignored: "
                        + ", ".join(envs.registered_names()))
    parser.add_argument("--obs", default="state", choices=["state"],
                        help="observation encoder: 'state' = ground-truth object vectors "
                        "(ROCA:state)")
    parser.add_argument("--preset", choices=list(PRESETS), default=None,
                        help="hyperparameters: 'paper' or 'quick' (default: quick on a CPU, "
                        "paper on an accelerator)")
    parser.add_argument("--seeds", type=int, default=1, help="independent seeds, vmapped")
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument("--steps", type=int, default=None, help="total environment steps")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="override a config field (repeatable), e.g. --set gamma=0.95")
    parser.add_argument("--run-dir", default=None)
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --run-dir from its newest checkpoint")
    parser.add_argument("--stop-after", type=int, default=None, metavar="N",
                        help="stop after N evaluations in this invocation (checkpointed; "
                        "continue with --resume), e.g. to split a run across sessions")
    return parser.parse_args(argv)


def build_config(args, parser_error) -> TrainConfig:
    overrides = {}
    for item in args.set:
        if "=" not in item:
            parser_error(f"--set {item!r}: expected FIELD=VALUE")
        field, value = item.split("=", 1)
        overrides[field] = _parse_value(value)
    if args.steps is not None:
        overrides["total_steps"] = args.steps
    preset = args.preset
    if preset is None:
        preset = "quick" if jax.default_backend() == "cpu" else "paper"
        print(f"no --preset given: using '{preset}' on {jax.default_backend()}")
    return make_config(envs.resolve_name(args.task), preset, obs_mode=args.obs, **overrides)


def _finite_metrics(metrics) -> str | None:
    for name in LOSS_METRICS + ("alpha",):
        values = np.asarray(metrics[name])
        if not np.isfinite(values).all():
            return f"{name} (seeds {np.flatnonzero(~np.isfinite(values)).tolist()})"
    return None


@jax.jit
def _params_finite(train_state):
    leaves = [x for x in jax.tree.leaves(train_state) if jnp.issubdtype(x.dtype, jnp.floating)]
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


def random_baseline(trainer, episodes: int = 100, seed: int = 0) -> float:
    env, params = trainer.env, trainer.env_params
    out = jax.jit(lambda k: run_episodes(env, params, uniform_random_policy(env, params), k,
                                         episodes))(jax.random.key(seed))
    return float(np.mean(out["return"]))


def main(argv=None) -> dict:
    args = parse_args(argv)

    def error(message):
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(2)

    if args.seeds < 1:
        error(f"--seeds={args.seeds} must be at least 1")
    try:
        if args.resume:
            if args.run_dir is None or not os.path.exists(os.path.join(args.run_dir,
                                                                       "config.json")):
                error(f"--resume needs --run-dir of an existing run (with config.json); "
                      f"got {args.run_dir!r}")
            with open(os.path.join(args.run_dir, "config.json")) as f:
                saved = json.load(f)
            config = TrainConfig.from_json(json.dumps(saved["config"]))
            num_seeds, first_seed = saved["seeds"], saved["first_seed"]
            print(f"resuming {args.run_dir} with its saved config ({num_seeds} seeds)")
        else:
            config = build_config(args, error)
            num_seeds, first_seed = args.seeds, args.seed
        trainer = make_train(config)
    except ValueError as err:
        error(str(err))
    config = trainer.config
    preset_tag = args.preset or ("quick" if jax.default_backend() == "cpu" else "paper")
    run_dir = args.run_dir or os.path.join(
        "runs", f"{config.task.lower()}-{preset_tag}-{config.obs_mode}-s{num_seeds}")
    os.makedirs(run_dir, exist_ok=True)

    keys = jax.vmap(jax.random.key)(jnp.arange(first_seed, first_seed + num_seeds))
    configs = stack_configs([config] * num_seeds)
    init = jax.jit(jax.vmap(trainer.init))
    chunk = jax.jit(jax.vmap(trainer.run_chunk))
    ckpt = Checkpointer(os.path.join(run_dir, "checkpoints"))
    log = RunLog(run_dir, num_seeds)

    t0 = time.perf_counter()
    runner = init(keys, configs)
    start = 0
    if args.resume:
        step = ckpt.latest_step()
        if step is None:
            error(f"no checkpoint in {ckpt.directory} to resume from")
        runner = ckpt.restore(runner, step)
        start = step
        log.truncate(step)
        print(f"restored checkpoint after evaluation {step} of {config.num_evals}")
    else:
        with open(os.path.join(run_dir, "config.json"), "w") as f:
            json.dump({"config": json.loads(config.to_json()), "seeds": num_seeds,
                       "first_seed": first_seed, "device": jax.devices()[0].device_kind}, f,
                      indent=2)
        log.truncate(-1)
    jax.block_until_ready(runner)
    print(f"{config.task}: {num_seeds} seed(s), {config.total_steps:,} env steps each, "
          f"{config.num_envs} envs, buffer {config.buffer_size:,}, batch {config.batch_size}; "
          f"init + prefill {time.perf_counter() - t0:.1f}s; run folder {run_dir}")

    steps_per_chunk = config.iters_per_eval * config.num_envs * num_seeds
    stop = config.num_evals if args.stop_after is None else min(
        config.num_evals, start + args.stop_after)
    for i in range(start, stop):
        t_chunk = time.perf_counter()
        runner, metrics = chunk(runner, configs)
        metrics = jax.tree.map(np.asarray, metrics)
        seconds = time.perf_counter() - t_chunk
        bad = _finite_metrics(metrics)
        if bad is None and not bool(_params_finite(runner.train)):
            bad = "parameters"
        if bad is not None:
            print(f"error: non-finite {bad} at environment step {int(metrics['env_steps'][0]):,} "
                  f"(evaluation {i + 1}); the last good checkpoint is number "
                  f"{ckpt.latest_step()} in {ckpt.directory}", file=sys.stderr)
            raise SystemExit(1)
        log.write(i + 1, metrics)
        ckpt.save(i + 1, runner)
        done = (i + 1) / config.num_evals
        bar = "#" * int(20 * done) + "." * (20 - int(20 * done))
        ret = metrics["eval_return"]
        print(f"[{bar}] {int(metrics['env_steps'][0]):>9,} steps  "
              f"{steps_per_chunk / seconds:>9,.0f} steps/s  eval return {ret.mean():+.3f}"
              f" +- {ret.std():.3f}  sampled {metrics['eval_return_sampled'].mean():+.3f}  "
              f"train return {metrics['train_return'].mean():+.3f}  "
              f"alpha {metrics['alpha'].mean():.4f}", flush=True)
    log.close()
    if stop < config.num_evals:
        print(f"stopped after evaluation {stop} of {config.num_evals}; continue with "
              f"--resume --run-dir {run_dir}")
        return {"run_dir": run_dir, "stopped_at": stop}

    baseline = random_baseline(trainer)
    rows = log.rows()
    final = [r["eval_return"] for r in rows if r["chunk"] == config.num_evals]
    plot_curve(rows, os.path.join(run_dir, "eval_curve.png"),
               f"ROCA:{config.obs_mode} {config.task} ({num_seeds} seeds)", baseline)
    summary = {"task": config.task, "final_eval_return_mean": float(np.mean(final)),
               "final_eval_return_std": float(np.std(final)), "random_policy_return": baseline,
               "run_dir": run_dir}
    print(f"final evaluation return {summary['final_eval_return_mean']:+.3f} +- "
          f"{summary['final_eval_return_std']:.3f} over {num_seeds} seed(s); uniform random "
          f"policy {baseline:+.3f}")
    return summary


if __name__ == "__main__":
    main()
