"""``python -m roca_jax.evaluate``: play a trained run's policy again, as many episodes as asked.

    python -m roca_jax.evaluate --run-dir RUN [--run-dir RUN2 ...] [--episodes 30]
        [--unseen-episodes 100] [--seed 0] [--slate-run-dir DIR] [--checkpoint]
        [--out FILE.json]

A finished run of ``roca_jax.train`` leaves its members' policies in ``RUN/policy/`` (orbax;
the actor's parameters, with the online encoder's for the ALGOs that train one, or OCRL's
PPO parameters: about 9 MB a seed at the paper's sizes, where the whole training state with
its replay buffer is over 1.5 GB). This command rebuilds the run's trainer from
``RUN/config.json`` (the task, the ALGO, the sizes; the frozen SLATE from the folder the run
recorded, or the task's committed one when that folder is not on this machine, said aloud),
restores the policies and plays ``--episodes`` greedy episodes and as many with sampled
actions per member, with the training loop's own evaluation (``Trainer.evaluate``, or the
OCRL loop's), plus ``--unseen-episodes`` with unseen distractor colours for Object Reaching
(the paper's 100, for every ALGO). ``--checkpoint`` takes the
policies from the newest training checkpoint instead, for a run that was stopped before its
end. The same run, seed and episode counts give the same numbers on the same device.

It prints each member's greedy and sampled return and success rate and their mean and
standard deviation over members, and writes them as JSON with ``--out``.

Several ``--run-dir`` pool their members, for seeds trained as separate runs (the paper's
"three models x 100 episodes" when each seed had a run of its own): the runs must share the
task, the ALGO and the observations, and the mean and standard deviation are over every
member of every run. The evaluation keys are split over the pooled members in order, so
runs of seeds 0, 1 and 2 are played on the same episodes as one run that vmapped the three.
Runs of one config (all but their seeds equal, the same SLATE folder) play through one
jitted function, compiled once for runs with as many members, whatever else is in the pool;
runs that differ further each compile their own (``programs`` in the JSON says how many
were compiled).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
from typing import Any, NamedTuple

import jax
import numpy as np

from roca_jax.checkpoint import POLICY_DIR, Checkpointer, open_existing
from roca_jax.cli import finite_or_none, read_run_config, sweep_members
from roca_jax.config import TrainConfig, stack_configs

#: The evaluation figures reported, in this order, where the task has them
#: (``eval_timeout``: the share of greedy episodes that ran to the time limit).
FIGURES = ("eval_return", "eval_success", "eval_return_sampled", "eval_success_sampled",
           "eval_return_unseen", "eval_success_unseen", "eval_timeout")


def parse_args(argv=None):
    parser = argparse.ArgumentParser(prog="python -m roca_jax.evaluate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run-dir", required=True, action="append", dest="run_dirs",
                        help="a run folder of roca_jax.train; repeat it to pool the members "
                        "of runs that differ only in their seeds")
    parser.add_argument("--episodes", type=int, default=None,
                        help="greedy episodes per member, and as many sampled (default: the "
                        "run's eval_episodes)")
    parser.add_argument("--unseen-episodes", type=int, default=None,
                        help="Object Reaching: greedy episodes with unseen distractor colours "
                        "(default: the run's unseen_eval_episodes)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the evaluation episodes")
    parser.add_argument("--slate-run-dir", default=None,
                        help="the frozen SLATE to read frames with (default: the run's)")
    parser.add_argument("--checkpoint", action="store_true",
                        help="the newest training checkpoint's policies, not RUN/policy")
    parser.add_argument("--out", default=None, help="JSON file for the results")
    return parser.parse_args(argv)


def slate_folder(saved: dict, config: TrainConfig, given: str | None) -> str | None:
    """The SLATE run folder to encode with: ``given``, else the one the run recorded when it
    exists here, else the task's committed encoder (said aloud: a run folder copied from
    another machine records that machine's path)."""
    if config.obs_mode != "slots":
        return None
    if given is not None:
        return given
    recorded = saved.get("slate_run_dir")
    if recorded and os.path.isdir(recorded):
        return recorded
    from roca_jax.pretrain import find_checkpoint

    found = find_checkpoint(config.task, config.slate_preset)
    print(f"the run's SLATE folder {recorded!r} is not on this machine: using {found}, the "
          f"task's {config.slate_preset} encoder (pass --slate-run-dir to choose another)")
    return found


def load_policies(trainer, run_dir: str, member_configs: list, from_checkpoint: bool):
    """The members' stacked policy parameters, from ``run_dir/policy`` or, with
    ``from_checkpoint``, from the newest checkpoint's training state, and the evaluation
    after which they were saved."""
    configs = stack_configs(member_configs)
    keys = jax.vmap(jax.random.key)(np.arange(len(member_configs)))
    runner = jax.eval_shape(jax.vmap(trainer.init), keys, configs)
    ckpt = saved_checkpoints(run_dir, from_checkpoint)
    if from_checkpoint:
        return trainer.policy_params(ckpt.restore(runner).train), ckpt.latest_step()
    return ckpt.restore(trainer.policy_params(runner.train)), ckpt.latest_step()


def restore_run(saved: dict, config: TrainConfig, env, env_params, slate_dir: str | None,
                run_dir: str, from_checkpoint: bool):
    """For a run of the SAC-family ALGOs: ``(trainer, stacked policies, step, seeds,
    points)``, the trainer rebuilt from ``config`` (a :func:`roca_jax.trainer.prepare`-d one)
    with the frozen SLATE of ``slate_dir`` (None: no encoder), and its members' policies
    restored as :func:`load_policies` does."""
    from roca_jax.slate import SlateEncoder
    from roca_jax.trainer import make_train

    encoder = None if slate_dir is None else SlateEncoder.from_run_dir(slate_dir)
    trainer = make_train(config, encoder=encoder, env=(env, env_params))
    member_configs, member_seeds, points = sweep_members(
        trainer.config, saved.get("sweep", {}), int(saved.get("seeds", 1)),
        int(saved.get("first_seed", 0)))
    policies, step = load_policies(trainer, run_dir, member_configs, from_checkpoint)
    return trainer, policies, step, member_seeds, points


def saved_checkpoints(run_dir: str, from_checkpoint: bool) -> Checkpointer:
    """The run's training checkpoints (``from_checkpoint``) or its saved policies, or
    ``FileNotFoundError`` saying which is missing and what to do instead."""
    folder = os.path.join(run_dir, "checkpoints" if from_checkpoint else POLICY_DIR)
    ckpt = open_existing(folder)
    if ckpt is None and from_checkpoint:
        raise FileNotFoundError(f"no checkpoint in {os.path.abspath(folder)}")
    if ckpt is None:
        raise FileNotFoundError(
            f"{folder} holds no saved policy: a run writes it when it finishes; for a run "
            f"stopped before its end, pass --checkpoint to use its newest checkpoint")
    return ckpt


def ppo_setup(saved: dict, config, env, env_params, slate_dir, run_dir: str,
              from_checkpoint: bool):
    """For an ``ocrl`` run: ``(evaluate, stacked PPO parameters, step, seeds, points,
    PPO config)``, with the run's own PPO settings and the training loop's greedy and
    sampled evaluation (and, on Object Reaching, its unseen-colour episodes)."""
    from roca_jax import ocrl_cli, ppo

    ppo_config = ocrl_cli.make_ppo_config(config, ocrl_cli.saved_ppo_fields(saved))
    encode_fn = ocrl_cli.encoder_fn(config, env, env_params, slate_dir)
    train = ppo.make_ppo_train(env, env_params, ppo_config, encode_fn)
    init, _ = train.functions()
    first, count = int(saved.get("first_seed", 0)), int(saved.get("seeds", 1))
    seeds = [first + s for s in range(count)]
    runner = jax.eval_shape(jax.vmap(init), jax.vmap(jax.random.key)(np.asarray(seeds)))
    ckpt = saved_checkpoints(run_dir, from_checkpoint)
    params = ckpt.restore(runner).params if from_checkpoint else ckpt.restore(runner.params)
    evaluate = ocrl_cli.make_evaluate(env, env_params, config, train.model, encode_fn)
    return evaluate, params, ckpt.latest_step(), seeds, [{} for _ in seeds], ppo_config


class Run(NamedTuple):
    """One run folder, ready to play: its prepared config, its evaluation function, the
    members' stacked policies, where they came from, each member's seed and grid point, and
    what its evaluation program is built from (``program``: runs whose ``program`` is equal
    play the same program, so pooled runs of one config compile it once)."""
    config: TrainConfig
    evaluate: Any
    policies: Any
    source: str
    seeds: list
    points: list
    program: tuple


def setup_run(run_dir: str, args, error) -> Run:
    """One run folder's :class:`Run`, or ``error(message)`` when it cannot be evaluated (no
    config, no policy, a damaged file)."""
    if not os.path.exists(os.path.join(run_dir, "config.json")):
        error(f"--run-dir {run_dir!r} is not a training run: it has no config.json")
    from roca_jax.trainer import prepare

    try:
        saved = read_run_config(run_dir)
        config = TrainConfig.from_json(json.dumps(saved["config"]))
        changes = {}
        if args.episodes is not None:
            changes["eval_episodes"] = args.episodes
        if args.unseen_episodes is not None:
            changes["unseen_eval_episodes"] = args.unseen_episodes
        config, env, env_params = prepare(config.replace(**changes))
        slate_dir = slate_folder(saved, config, args.slate_run_dir)
        if config.algo == "ocrl":
            evaluate, policies, step, member_seeds, points, ppo_config = ppo_setup(
                saved, config, env, env_params, slate_dir, run_dir, args.checkpoint)
        else:
            trainer, policies, step, member_seeds, points = restore_run(
                saved, config, env, env_params, slate_dir, run_dir, args.checkpoint)
            config, evaluate, ppo_config = trainer.config, trainer.evaluate, None
    except (ValueError, FileNotFoundError) as err:
        error(str(err))
    source = f"checkpoint {step}" if args.checkpoint else f"policy saved after evaluation {step}"
    program = (config, ppo_config, None if slate_dir is None else os.path.realpath(slate_dir))
    return Run(config, evaluate, policies, source, member_seeds, points, program)


def play(runs: list, keys) -> tuple[dict, int]:
    """Every pooled member's evaluation, in order, with one key each, and how many programs
    were compiled for it. Each run is played as its own batch of members, as it was
    trained; runs that share their program (the same prepared config and SLATE folder) play
    through one jitted function, so runs with as many members compile it once, also when
    other runs in the pool differ. (Stacking
    the runs into one batch instead was slower on the 2-core CPU: session 50, NOTES.)"""
    # Runs are grouped by equal programs (a list searched by ==: the config need not be
    # hashable); a group's one jitted function compiles once per member count in it.
    groups: list[tuple[tuple, object, set]] = []
    per_run, start = [], 0
    for run in runs:
        group = next((g for g in groups if g[0] == run.program), None)
        if group is None:
            group = (run.program, jax.jit(jax.vmap(run.evaluate)), set())
            groups.append(group)
        count = len(run.seeds)
        group[2].add(count)
        out = group[1](run.policies, keys[start:start + count])
        per_run.append({k: np.asarray(v) for k, v in out.items()})
        start += count
    programs = sum(len(counts) for _, _, counts in groups)
    return {k: np.concatenate([m[k] for m in per_run]) for k in per_run[0]}, programs


#: What runs pooled by several ``--run-dir`` must share.
POOLED_FIELDS = ("task", "algo", "obs_mode", "eval_episodes", "unseen_eval_episodes")


def main(argv=None) -> dict:
    args = parse_args(argv)

    def error(message):
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(2)

    for name in ("episodes", "unseen_episodes"):
        value = getattr(args, name)
        if value is not None and value < (1 if name == "episodes" else 0):
            error(f"--{name.replace('_', '-')}={value} must be at least "
                  f"{1 if name == 'episodes' else 0}")
    if len(set(map(os.path.abspath, args.run_dirs))) < len(args.run_dirs):
        error(f"--run-dir names a folder twice ({', '.join(args.run_dirs)}): each run's "
              f"members would be counted twice")
    runs = [setup_run(run_dir, args, error) for run_dir in args.run_dirs]
    config = runs[0].config
    for run_dir, run in zip(args.run_dirs[1:], runs[1:], strict=True):
        for field in POOLED_FIELDS:
            here, there = getattr(config, field), getattr(run.config, field)
            if here != there:
                hint = (" (pass --episodes / --unseen-episodes to play the same number)"
                        if "episodes" in field else "")
                error(f"the runs cannot be pooled: {field} is {here!r} in "
                      f"{args.run_dirs[0]} and {there!r} in {run_dir}{hint}")
    total = sum(len(run.seeds) for run in runs)
    keys = jax.random.split(jax.random.key(args.seed), total)
    metrics, programs = play(runs, keys)
    sources = [run.source for run in runs]
    source = sources[0] if len(set(sources)) == 1 else "; ".join(
        f"{d}: {s}" for d, s in zip(args.run_dirs, sources, strict=True))
    print(f"{config.task}, {config.algo} ({config.obs_mode}), {total} member(s)"
          + (f" of {len(runs)} runs ("
             + ("one program" if programs == 1 else "a program each" if programs == len(runs)
                else f"{programs} programs") + ")"
             if len(runs) > 1 else "") + f", {source}; "
          f"{config.eval_episodes} greedy and {config.eval_episodes} sampled episodes each"
          + (f", {config.unseen_eval_episodes} with unseen colours"
             if "eval_success_unseen" in metrics else ""))
    rows, m = [], 0
    for r, run in enumerate(runs):
        for seed, point in zip(run.seeds, run.points, strict=True):
            row = {"member": m, "seed": seed, **({"run": r} if len(runs) > 1 else {}),
                   **point, **{k: float(metrics[k][m]) for k in FIGURES if k in metrics}}
            rows.append(row)
            label = " ".join(f"{k}={v:g}" for k, v in point.items())
            where = f" ({args.run_dirs[r]})" if len(runs) > 1 else ""
            print(f"  seed {seed}{' ' + label if label else ''}{where}: "
                  + "  ".join(f"{k} {row[k]:+.3f}" for k in FIGURES if k in row))
            m += 1
    summary = {k: {"mean": float(metrics[k].mean()), "std": float(metrics[k].std())}
               for k in FIGURES if k in metrics}
    print("  mean +- std: " + "  ".join(f"{k} {v['mean']:+.3f} +- {v['std']:.3f}"
                                         for k, v in summary.items()))
    result = {"run_dirs": [os.path.abspath(d) for d in args.run_dirs], "task": config.task,
              "algo": config.algo, "obs_mode": config.obs_mode, "source": source,
              "episodes": config.eval_episodes,
              "unseen_episodes": (config.unseen_eval_episodes
                                  if "eval_success_unseen" in metrics else None),
              "seed": args.seed, "device": jax.devices()[0].device_kind,
              "date": datetime.date.today().isoformat(),
              "command": "python -m roca_jax.evaluate " + " ".join(
                  sys.argv[1:] if argv is None else argv),
              "programs": programs, "members": rows, "summary": summary}
    if len(runs) == 1:
        result["run_dir"] = result["run_dirs"][0]
    if args.out:
        with open(args.out, "w") as f:  # strict JSON: a non-finite figure is written as null
            json.dump(finite_or_none(result), f, indent=2, allow_nan=False)
        print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
