"""``python -m roca_jax.train``: train ROCA on a task, several seeds vmapped in one program.

``--algo`` picks the agent: ROCA (the default) or one of the paper's comparison systems (the
list below), each a configuration of the one compiled SAC training loop
(``roca_jax.trainer``), except ``ocrl``, PPO over frozen slots (``roca_jax.ppo``), which
writes the same run folder.

The run folder (``--run-dir``, default ``runs/<task>-<preset>-<obs>-s<seeds>``) receives
``config.json``, ``metrics.jsonl`` (one line per evaluation and seed), TensorBoard event files
under ``tb/``, orbax checkpoints under ``checkpoints/`` (after every evaluation, or every
``--checkpoint-every`` N-th, the newest two kept), ``eval_curve.png`` and, once the run has
finished, ``policy/`` (the members' policies alone, for ``python -m roca_jax.evaluate``).
``--resume``
continues a run from its newest checkpoint with the run's saved config and gives the same
numbers as a run that was never interrupted.

Observations (``--obs``): ``slots`` (the default for the paper's tasks; ROCA) reads rendered
frames through the frozen pre-trained SLATE of the task, found by task name
(``pretrained/slate/<Task>``, then ``checkpoints/slate/<Task>``, or ``--slate-run-dir``); when
none exists the run first pre-trains one (``python -m roca_jax.pretrain`` with the config's
``slate_preset``: quick on a CPU, paper on an accelerator) and says so. ``state`` (the default
for Navigation3x3, the CPU test task) reads ground-truth object vectors (ROCA:state).

Evaluation: every ``eval_every`` environment steps, ``eval_episodes`` episodes with the
greedy policy (the actor's most probable action, or ``tanh(mean)`` for continuous actions)
and as many sampled from the policy, per seed: return and success rate. Object Reaching also
reports the greedy success rate over ``unseen_eval_episodes`` episodes with unseen distractor
colours. The printed figures and the final summary are mean and std over seeds.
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
from roca_jax.checkpoint import POLICY_DIR, Checkpointer, save_policy
from roca_jax.cli import (
    add_nondeterministic_argument,
    claim_run_dir,
    default_preset,
    host_cpu,
    parse_overrides,
    parse_sweep,
    read_run_config,
    request_gpu_determinism,
    sweep_members,
)
from roca_jax.config import (
    ALGOS,
    OBS_MODES,
    PIXEL_ALGOS,
    PRESETS,
    TrainConfig,
    check_field_names,
    make_config,
    stack_configs,
)
from roca_jax.evaluation import run_episodes, uniform_random_policy
from roca_jax.run_log import RunLog, plot_curve
from roca_jax.sharding import (
    describe,
    initialize_distributed,
    jit_members,
    member_mesh,
    shard_members,
)
from roca_jax.slate import SlateEncoder
from roca_jax.trainer import make_train, prepare

#: Tasks whose ``--obs`` default is ``state``: Navigation3x3 is not a task of the paper, only
#: the CPU learning-test task (its tests and results use ground-truth vectors).
STATE_DEFAULT_TASKS = ("Navigation3x3",)

LOSS_METRICS = ("critic_loss", "actor_loss", "transition_loss", "reward_loss",
                "temperature_loss")


def parse_args(argv=None):
    algos = "\n".join(f"  {name:<20} {text}" for name, text in ALGOS.items())
    parser = argparse.ArgumentParser(prog="python -m roca_jax.train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=f"--algo values:\n{algos}")
    parser.add_argument("--task", default="navigation5x5",
                        help="task name, case and '_' ignored: "
                        + ", ".join(envs.registered_names()))
    parser.add_argument("--algo", default="roca", choices=list(ALGOS), metavar="ALGO",
                        help="the agent (default roca): " + "; ".join(
                            f"{name}: {text}" for name, text in ALGOS.items()))
    parser.add_argument("--obs", default=None, choices=list(OBS_MODES),
                        help="observation encoder: 'slots' = frozen pre-trained SLATE on "
                        "rendered frames (ROCA; default, except for Navigation3x3), 'state' = "
                        "ground-truth object vectors (ROCA:state), 'pixels' = the raw frames "
                        "(the only mode, and the default, of " + ", ".join(PIXEL_ALGOS)
                        + ", whose encoder trains online)")
    parser.add_argument("--ppo-set", action="append", default=[], metavar="FIELD=VALUE",
                        help="--algo ocrl: override a PPOConfig field (repeatable), e.g. "
                        "--ppo-set num_steps=32")
    parser.add_argument("--slate-run-dir", default=None,
                        help="slots mode: the SLATE run folder to read (default: found by "
                        "task name, pre-trained first if missing)")
    parser.add_argument("--slate-set", action="append", default=[], metavar="FIELD=VALUE",
                        help="slots mode, when a SLATE must be pre-trained first: override a "
                        "SlateConfig field of that pre-training (repeatable), e.g. "
                        "--slate-set steps=500")
    parser.add_argument("--preset", choices=list(PRESETS), default=None,
                        help="hyperparameters: 'paper' or 'quick' (default: quick on a CPU, "
                        "paper on an accelerator)")
    parser.add_argument("--seeds", type=int, default=1, help="independent seeds, vmapped")
    parser.add_argument("--seed", type=int, default=None, help="first seed (default 0)")
    parser.add_argument("--steps", type=int, default=None, help="total environment steps")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="override a config field (repeatable), e.g. --set gamma=0.95")
    parser.add_argument("--sweep", action="append", default=[], metavar="FIELD=V1,V2,...",
                        help="a grid over numeric config fields (repeatable: the product of "
                        "all), every point with every seed, all in one compiled program, "
                        "e.g. --sweep target_entropy_coef=0.3,0.6")
    parser.add_argument("--devices", type=int, default=None,
                        help="spread the vmapped members over this many local devices "
                        "(default: all visible; lowered to a divisor of the member count)")
    parser.add_argument("--run-dir", default=None)
    add_nondeterministic_argument(parser)
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --run-dir from its newest checkpoint")
    parser.add_argument("--overwrite", action="store_true",
                        help="start afresh in a run folder that already holds a run (its "
                        "files are removed; without this such a folder is refused)")
    parser.add_argument("--stop-after", type=int, default=None, metavar="N",
                        help="stop after N evaluations in this invocation (checkpointed; "
                        "continue with --resume), e.g. to split a run across sessions")
    parser.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                        help="stop after the first evaluation that ends this many seconds "
                        "after the start (checkpointed; continue with --resume): for machines "
                        "lent for a fixed time")
    parser.add_argument("--checkpoint-every", type=int, default=1, metavar="N",
                        help="checkpoint after every N-th evaluation (default 1), and always "
                        "after the last one of this invocation: a checkpoint holds the whole "
                        "replay buffer, gigabytes at the paper's sizes; a crash loses at most "
                        "the N - 1 evaluations since the last one")
    return parser.parse_args(argv)


def build_config(args, parser_error) -> TrainConfig:
    overrides = parse_overrides(args.set, parser_error)
    if args.steps is not None:
        overrides["total_steps"] = args.steps
    preset = default_preset(args.preset)
    task = envs.resolve_name(args.task)
    if "algo" in overrides and overrides.pop("algo") != args.algo:
        parser_error("give the agent with --algo, not --set algo=...")
    obs = args.obs
    if "obs_mode" in overrides:
        if obs is not None and overrides["obs_mode"] != obs:
            parser_error(f"--set obs_mode={overrides['obs_mode']} contradicts --obs {obs}")
        obs = overrides.pop("obs_mode")
    if args.algo in PIXEL_ALGOS:
        if obs not in (None, "pixels"):
            parser_error(f"--algo {args.algo} trains its encoder online from the raw frames: "
                         f"it needs --obs pixels (its default), not --obs {obs}")
        obs = "pixels"
    if obs is None:
        obs = "state" if task in STATE_DEFAULT_TASKS else "slots"
    return make_config(task, preset, obs_mode=obs, algo=args.algo, **overrides)


def check_resume_arguments(args, saved: TrainConfig, num_seeds: int, sweep: dict,
                           parser_error, first_seed: int = 0) -> None:
    """A resumed run keeps its saved config: ``--set``, ``--steps``, ``--seeds``, ``--seed``
    and ``--sweep`` may only repeat what it was started with (the same command line with
    ``--resume`` continues it); anything else is an error naming what differs, not a setting
    silently dropped."""
    overrides = parse_overrides(args.set, parser_error)
    if args.steps is not None:
        overrides["total_steps"] = args.steps
    try:
        check_field_names(overrides)
    except ValueError as err:
        parser_error(str(err))
    differ = {name: (getattr(saved, name), value) for name, value in overrides.items()
              if getattr(saved, name) != value}
    if args.seeds != 1 and args.seeds != num_seeds:
        differ["seeds"] = (num_seeds, args.seeds)
    if args.seed is not None and args.seed != first_seed:
        differ["seed"] = (first_seed, args.seed)
    if args.sweep and parse_sweep(args.sweep, TrainConfig, parser_error) != sweep:
        differ["sweep"] = (sweep, " ".join(args.sweep))
    if differ:
        said = ", ".join(f"{name} (saved {old!r}, given {new!r})"
                         for name, (old, new) in differ.items())
        parser_error(f"--resume continues the run with its saved config; these differ from "
                     f"it: {said}. Drop them, or start a new run in another --run-dir")


def find_or_pretrain_slate(config: TrainConfig, slate_overrides: list[str] = ()) -> str:
    """The SLATE run folder for ``config.task`` (:func:`roca_jax.pretrain.find_checkpoint`);
    when there is none, pre-train one first with ``config.slate_preset`` (said aloud), into
    ``checkpoints/slate/<Task>`` (resuming an interrupted run found there). ``slate_overrides``:
    ``FIELD=VALUE`` items passed to the pre-training as ``--set``."""
    from roca_jax import pretrain

    try:
        return pretrain.find_checkpoint(config.task, config.slate_preset)
    except FileNotFoundError:
        pass
    run_dir = pretrain.default_run_dir(config.task, config.slate_preset)
    print(f"no pre-trained SLATE for {config.task} (looked in "
          f"{', '.join(pretrain.checkpoint_candidates(config.task, config.slate_preset))}): "
          f"pre-training one first "
          f"with the '{config.slate_preset}' preset into {run_dir}, then training ROCA",
          flush=True)
    argv = ["--task", config.task, "--preset", config.slate_preset, "--run-dir", run_dir]
    for item in slate_overrides:
        argv += ["--set", item]
    ckpts = os.path.join(run_dir, "checkpoints")
    if os.path.isdir(ckpts) and any(name.isdigit() for name in os.listdir(ckpts)):
        argv.append("--resume")
    elif os.path.exists(os.path.join(run_dir, "config.json")) or os.path.isdir(ckpts):
        argv.append("--overwrite")  # an earlier attempt that never reached a checkpoint
    pretrain.main(argv)
    return pretrain.find_checkpoint(config.task, config.slate_preset)


def _finite_metrics(metrics) -> str | None:
    for name in LOSS_METRICS + ("alpha",):
        if name not in metrics:  # e.g. direct-Q ALGOs have no world-model losses
            continue
        values = np.asarray(metrics[name])
        if not np.isfinite(values).all():
            return f"{name} (seeds {np.flatnonzero(~np.isfinite(values)).tolist()})"
    return None


@jax.jit
def _params_finite(train_state):
    leaves = [x for x in jax.tree.leaves(train_state) if jnp.issubdtype(x.dtype, jnp.floating)]
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


#: What a training run writes into its folder (and ``--overwrite`` removes).
RUN_FILES = ("config.json", "metrics.jsonl", "tb", "checkpoints", "eval_curve.png",
             POLICY_DIR)


def run_preset_tag(args) -> str:
    """The preset named on the command line, else the one a run on this backend gets."""
    return args.preset or ("quick" if jax.default_backend() == "cpu" else "paper")


def default_run_dir(config: TrainConfig, preset_tag: str, num_seeds: int) -> str:
    """``runs/<task>-<preset>-<obs>-s<seeds>``, with ``-<algo>`` before ``-s`` for an ALGO
    other than roca."""
    algo = "" if config.algo == "roca" else f"-{config.algo}"
    return os.path.join(
        "runs", f"{config.task.lower()}-{preset_tag}-{config.obs_mode}{algo}-s{num_seeds}")


def algo_title(config: TrainConfig) -> str:
    if config.algo == "roca":
        return "ROCA" if config.obs_mode == "slots" else "ROCA:state"
    return f"{config.algo} ({config.obs_mode})"


def random_baseline(trainer, episodes: int = 100, seed: int = 0) -> float:
    env, params = trainer.env, trainer.env_params
    return random_policy_return(env, params, episodes, seed)


def random_policy_return(env, params, episodes: int = 100, seed: int = 0) -> float:
    out = jax.jit(lambda k: run_episodes(env, params, uniform_random_policy(env, params), k,
                                         episodes))(jax.random.key(seed))
    return float(np.mean(out["return"]))


def main(argv=None) -> dict:
    args = parse_args(argv)
    deterministic = request_gpu_determinism(not args.nondeterministic)
    initialize_distributed()

    def error(message):
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(2)

    if args.seeds < 1:
        error(f"--seeds={args.seeds} must be at least 1")
    if args.checkpoint_every < 1:
        error(f"--checkpoint-every={args.checkpoint_every} must be at least 1")
    if args.time_limit is not None and not args.time_limit > 0:
        error(f"--time-limit={args.time_limit} must be positive")
    if args.stop_after is not None and args.stop_after < 1:
        error(f"--stop-after={args.stop_after} must be at least 1")
    t_start = time.perf_counter()
    slate_dir = args.slate_run_dir
    try:
        if args.resume:
            if args.run_dir is None or not os.path.exists(os.path.join(args.run_dir,
                                                                       "config.json")):
                error(f"--resume needs --run-dir of an existing run (with config.json); "
                      f"got {args.run_dir!r}")
            saved = read_run_config(args.run_dir)
            config = TrainConfig.from_json(json.dumps(saved["config"]))
            num_seeds, first_seed = saved["seeds"], saved["first_seed"]
            sweep = saved.get("sweep", {})
            check_resume_arguments(args, config, num_seeds, sweep, error, first_seed)
            recorded = saved.get("slate_run_dir")
            if recorded and not os.path.isdir(recorded):
                # A run folder moved from another machine records that machine's path: the
                # task's committed encoder instead (or --slate-run-dir), said aloud.
                from roca_jax.evaluate import slate_folder

                slate_dir = slate_folder(saved, config, slate_dir)
            else:
                slate_dir = recorded or slate_dir
            print(f"resuming {args.run_dir} with its saved config ({num_seeds} seeds)")
        else:
            config = build_config(args, error)
            num_seeds, first_seed = args.seeds, 0 if args.seed is None else args.seed
            sweep = parse_sweep(args.sweep, TrainConfig, error)
        # Everything checkable is checked before a SLATE is looked for (or pre-trained), and
        # before the run folder is claimed: --overwrite empties it, so a bad sweep value found
        # after that would cost the old run.
        config, env, env_params = prepare(config)
        if config.algo == "ocrl" and sweep:
            error("--sweep is not supported with --algo ocrl")
        member_configs, member_seeds, points = sweep_members(config, sweep, num_seeds,
                                                             first_seed)
        run_dir = args.run_dir or default_run_dir(config, run_preset_tag(args), num_seeds)
        if not args.resume:
            claim_run_dir(run_dir, args.overwrite, RUN_FILES, error)
        if config.algo == "ocrl":
            from roca_jax import ocrl_cli

            return ocrl_cli.run(args, config, env, env_params, num_seeds, first_seed,
                                slate_dir, run_dir, error,
                                saved if args.resume else None, t_start=t_start)
        encoder = None
        if config.obs_mode == "slots":
            if slate_dir is None:
                slate_dir = find_or_pretrain_slate(config, args.slate_set)
            encoder = SlateEncoder.from_run_dir(slate_dir)
            print(f"SLATE encoder: {slate_dir} ({encoder.num_slots} slots x "
                  f"{encoder.slot_dim}, resolution {encoder.config.resolution})")
        trainer = make_train(config, encoder=encoder, env=(env, env_params))
    except (ValueError, FileNotFoundError) as err:
        error(str(err))
    config = trainer.config
    os.makedirs(run_dir, exist_ok=True)

    members = len(member_seeds)
    keys = jax.vmap(jax.random.key)(jnp.asarray(member_seeds))
    configs = stack_configs(member_configs)
    if sweep:
        print(f"sweep of {len(points) // num_seeds} grid points x {num_seeds} seed(s) = "
              f"{members} members in one program: {sweep}")
    try:
        mesh = member_mesh(members, args.devices)
    except ValueError as err:
        error(str(err))
    print(describe(members, mesh))
    keys, configs = shard_members((keys, configs), mesh)
    init = jit_members(trainer.init, mesh)
    chunk = jit_members(trainer.run_chunk, mesh, donate=True)  # runner updated in place
    ckpt = Checkpointer(os.path.join(run_dir, "checkpoints"))
    log = RunLog(run_dir, members, [dict(seed=seed, **point)
                                    for seed, point in zip(member_seeds, points, strict=True)])

    t0 = time.perf_counter()
    runner = init(keys, configs)
    start = 0
    if args.resume:
        step = ckpt.latest_step()
        if step is None:
            error(f"no checkpoint in {ckpt.directory} to resume from")
        runner = shard_members(ckpt.restore(runner, step), mesh)
        start = step
        log.truncate(step)
        print(f"restored checkpoint after evaluation {step} of {config.num_evals}")
    else:
        with open(os.path.join(run_dir, "config.json"), "w") as f:
            json.dump({"config": json.loads(config.to_json()), "seeds": num_seeds,
                       "first_seed": first_seed, "sweep": sweep,
                       "slate_run_dir": None if slate_dir is None else os.path.abspath(
                           slate_dir),
                       "device": jax.devices()[0].device_kind, "host_cpu": host_cpu(),
                       "deterministic_gpu": deterministic}, f, indent=2)
        log.truncate(-1)
    jax.block_until_ready(runner)
    steps = f"{config.run_steps:,} env steps each"
    if config.run_steps != config.total_steps:
        steps += (f" (total_steps={config.total_steps:,} rounded up to the prefill's "
                  f"{config.prefill_iters * config.num_envs:,} + {config.num_evals} x "
                  f"{config.iters_per_eval * config.num_envs:,} between evaluations)")
    print(f"{config.task}: {num_seeds} seed(s), {steps}, "
          f"{config.num_envs} envs, buffer {config.buffer_size:,}, batch {config.batch_size}; "
          f"init + prefill {time.perf_counter() - t0:.1f}s; run folder {run_dir}")

    steps_per_chunk = config.iters_per_eval * config.num_envs * members
    point_members: dict[str, np.ndarray] = {}  # grid-point label -> its members' indices
    for m, point in enumerate(points):
        label = " ".join(f"{k}={v:g}" for k, v in point.items())
        point_members.setdefault(label, []).append(m)
    point_members = {k: np.asarray(v) for k, v in point_members.items()}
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
        if args.time_limit is not None and time.perf_counter() - t_start > args.time_limit:
            stop = i + 1  # checkpoint and stop here
        if (i + 1) % args.checkpoint_every == 0 or i + 1 == stop:
            ckpt.save(i + 1, runner)
        done = (i + 1) / config.num_evals
        bar = "#" * int(20 * done) + "." * (20 - int(20 * done))
        ret = metrics["eval_return"]
        print(f"[{bar}] {int(metrics['env_steps'][0]):>9,} steps  "
              f"{steps_per_chunk / seconds:>9,.0f} steps/s", flush=True)
        for label, index in point_members.items():
            unseen = ""
            if "eval_success_unseen" in metrics:
                u = metrics["eval_success_unseen"][index]
                unseen = f"  unseen colours {u.mean():.3f} +- {u.std():.3f}"
            success = metrics["eval_success"][index]
            print(f"    {label + ': ' if label else ''}eval return {ret[index].mean():+.3f} +- "
                  f"{ret[index].std():.3f}  success {success.mean():.3f} +- "
                  f"{success.std():.3f}{unseen}  sampled "
                  f"{metrics['eval_return_sampled'][index].mean():+.3f}  train return "
                  f"{metrics['train_return'][index].mean():+.3f}  alpha "
                  f"{metrics['alpha'][index].mean():.4f}", flush=True)
        if i + 1 == stop:
            break
    log.close()
    if stop < config.num_evals:
        print(f"stopped after evaluation {stop} of {config.num_evals}; continue with "
              f"--resume --run-dir {run_dir}")
        return {"run_dir": run_dir, "stopped_at": stop}

    # The members' policies alone (about 9 MB a seed at the paper's sizes, against over 1.5
    # GB for a checkpoint with its replay buffer), for roca_jax.evaluate on any machine.
    save_policy(run_dir, config.num_evals, trainer.policy_params(runner.train))
    baseline = random_baseline(trainer)
    rows = log.rows()
    plot_curve(rows, os.path.join(run_dir, "eval_curve.png"),
               f"{algo_title(config)} {config.task} ({num_seeds} seeds)", baseline,
               swept=list(sweep))
    last = [r for r in rows if r["chunk"] == config.num_evals]
    final = np.array([r["eval_return"] for r in last])
    summary = {"task": config.task, "obs_mode": config.obs_mode, "algo": config.algo,
               "final_eval_return_mean": float(np.mean(final)),
               "final_eval_return_std": float(np.std(final)), "random_policy_return": baseline,
               "run_dir": run_dir}
    successes = final_successes(last)
    summary.update(final_figures(successes))
    # Per grid point (one point, "", without a sweep): its seeds' final numbers.
    points = {label: final_figures({"eval_return": final, **successes}, index)
              for label, index in point_members.items()}
    if sweep:
        summary["points"] = points
    for label, point in points.items():
        print(f"final evaluation return {label + ': ' if label else ''}"
              f"{point['final_eval_return_mean']:+.3f} +- {point['final_eval_return_std']:.3f} "
              f"over {num_seeds} seed(s); uniform random policy {baseline:+.3f}")
    for label, point in points.items():
        if "final_eval_success_mean" not in point:
            break
        print(success_line(point, config, label))
    return summary


def final_successes(last_rows: list[dict]) -> dict:
    """``{name: per-seed values}`` of the success rates every final row has:
    ``eval_success`` and ``eval_success_unseen`` where the task logs them."""
    return {name: np.array([r[name] for r in last_rows])
            for name in ("eval_success", "eval_success_unseen")
            if last_rows and all(name in r for r in last_rows)}


def final_figures(values: dict, index=slice(None)) -> dict:
    """``final_{name}_mean`` and ``final_{name}_std`` of each per-seed array in ``values``,
    over the seeds ``index`` picks (default all)."""
    out = {}
    for name, v in values.items():
        out[f"final_{name}_mean"] = float(v[index].mean())
        out[f"final_{name}_std"] = float(v[index].std())
    return out


def success_line(point: dict, config, label: str = "") -> str:
    """The closing line of a run with a success rate, from its ``final_*`` figures."""
    line = (f"final success rate {label + ': ' if label else ''}"
            f"{point['final_eval_success_mean']:.3f} +- {point['final_eval_success_std']:.3f}")
    if "final_eval_success_unseen_mean" in point:
        line += (f"; with unseen distractor colours "
                 f"{point['final_eval_success_unseen_mean']:.3f} +- "
                 f"{point['final_eval_success_unseen_std']:.3f} "
                 f"({config.unseen_eval_episodes} episodes per seed)")
    return line


if __name__ == "__main__":
    main()
