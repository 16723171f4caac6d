"""Merge training runs that differ only in their seed into one run folder, for the paper's
mean +- std over seeds from runs made one seed at a time:

    python -m experiments.merge_seed_runs RUN_DIR [RUN_DIR ...] --out DIR [--baseline R]

From pixels a vmapped seed costs about as much as a run of its own (the frozen encoder fills
the card: NOTES "Whole loop from pixels", 838 environment steps/s for 1 seed, 936 for 8), so
a run of 3 seeds can be made as 3 runs of 1 (``python -m roca_jax.train ... --seeds 1 --seed
S``), each short enough for one call of the lent machine, and merged here; the result reads
like a vmapped run's folder (``compare_runs`` takes it).

Each ``RUN_DIR`` is a ``roca_jax.train`` folder (finished, or stopped with checkpoints). Their
configs must be equal (a field that a run made before it existed lacks counts as its default,
as ``--resume`` reads it; the merged ``config.json`` names such fields under
``defaults_filled_in``), and their seeds distinct; every run's rows are kept up to the last
evaluation that all of them reached. Writes ``DIR/config.json`` (the common config, ``seeds``
the count, ``seed_list``, ``merged_from`` (the runs' folders relative to ``DIR``), the
``devices`` and ``host_cpus`` they ran on), ``DIR/metrics.jsonl``
and ``DIR/eval_curve.png`` (``--baseline``: a return to draw as the uniform random policy's).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

from experiments.compare_runs import load_run
from roca_jax.config import TrainConfig
from roca_jax.run_log import plot_curve

#: The parts of a run's ``config.json`` that may differ between the runs merged (everything
#: else, the config and e.g. OCRL's PPO settings, must be equal).
PER_RUN = ("seeds", "first_seed", "slate_run_dir", "device", "host_cpu", "deterministic_gpu")


_DEFAULTS = {f.name: f.default for f in dataclasses.fields(TrainConfig)}


def with_defaults(config: dict, keys) -> dict:
    """``config`` (a ``config.json``'s ``"config"``) over ``keys``: its own value, else the
    :class:`TrainConfig` default (``None`` for a name that is no field)."""
    return {k: config[k] if k in config else _DEFAULTS.get(k) for k in sorted(keys)}


def merge(run_dirs: list[str], out: str) -> tuple[dict, list[dict]]:
    """``(config.json of the merged run written to ``out``, its metrics rows)``;
    ``ValueError`` naming what stops the runs from being one experiment."""
    if len(run_dirs) < 2:
        raise ValueError(f"merging needs at least two run folders, got {len(run_dirs)}")
    loaded = [load_run(d) for d in run_dirs]
    first_dir, (first, _) = run_dirs[0], loaded[0]
    # Every config field any of the runs names. A field that a run's config.json lacks was
    # added to TrainConfig after that run: it is read with its default, as
    # TrainConfig.from_json (and so --resume) reads that file.
    keys = set().union(*(saved["config"] for saved, _ in loaded))
    first_config = with_defaults(first["config"], keys)
    seeds: list[int] = []
    for run_dir, (saved, rows) in zip(run_dirs, loaded, strict=True):
        if saved.get("sweep"):
            raise ValueError(f"{run_dir} is a sweep ({sorted(saved['sweep'])}); merge runs "
                             f"of one configuration")
        # the config's fields, then the rest of config.json (e.g. OCRL's ppo_config)
        run_config = with_defaults(saved["config"], keys)
        pairs = [(k, first_config[k], run_config[k]) for k in run_config]
        pairs += [(k, first.get(k), saved.get(k)) for k in sorted(set(saved) | set(first))
                  if k not in PER_RUN and k != "config"]
        differ = [f"{k}: {a!r} in {first_dir}, {b!r} in {run_dir}" for k, a, b in pairs
                  if a != b]
        if differ:
            raise ValueError(f"the runs' configs differ ({', '.join(differ)})")
        # The encoder folder may lie elsewhere on each machine: compared by its name (the
        # task's committed SLATE is found by name), not by its path.
        if os.path.basename(str(saved.get("slate_run_dir"))) != os.path.basename(
                str(first.get("slate_run_dir"))):
            raise ValueError(f"{run_dir} encodes with {saved.get('slate_run_dir')}, {first_dir} "
                             f"with {first.get('slate_run_dir')}")
        run_seeds = sorted({int(r["seed"]) for r in rows})
        repeated = sorted(set(run_seeds) & set(seeds))
        if repeated:
            raise ValueError(f"seed(s) {repeated} of {run_dir} are also in an earlier run")
        seeds += run_seeds
    common = set.intersection(*({r["env_steps"] for r in rows} for _, rows in loaded))
    if not common:
        raise ValueError("the runs share no evaluation step")
    last = max(common)
    merged_rows = [r for _, rows in loaded for r in rows if r["env_steps"] <= last]

    def where(run_dir: str) -> str:
        # relative to the merged folder, so that the record holds in any checkout
        return os.path.relpath(run_dir, out)

    config = {k: v for k, v in first.items() if k not in PER_RUN}  # e.g. OCRL's ppo_config
    config["config"] = first_config
    filled = {d: sorted(keys - set(saved["config"]))
              for d, (saved, _) in zip(run_dirs, loaded, strict=True)}
    if any(filled.values()):
        config["defaults_filled_in"] = {where(d): f for d, f in filled.items() if f}
    config.update(seeds=len(seeds), first_seed=min(seeds), seed_list=sorted(seeds),
                  slate_run_dir=first.get("slate_run_dir"),
                  merged_from=[where(d) for d in run_dirs],
                  devices=[saved.get("device") for saved, _ in loaded],
                  host_cpus=[saved.get("host_cpu") for saved, _ in loaded],
                  deterministic_gpu=[saved.get("deterministic_gpu") for saved, _ in loaded])
    return config, merged_rows


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+")
    parser.add_argument("--out", required=True, help="the merged run folder to write")
    parser.add_argument("--baseline", type=float, default=None,
                        help="the uniform random policy's return, drawn on the curve")
    args = parser.parse_args(argv)
    if os.path.abspath(args.out) in {os.path.abspath(d) for d in args.run_dirs}:
        parser.error(f"--out {args.out} is one of the runs to merge")
    try:
        config, rows = merge(args.run_dirs, args.out)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "config.json"), "w") as f:
        json.dump(config, f, indent=2)
    with open(os.path.join(args.out, "metrics.jsonl"), "w") as f:
        f.writelines(json.dumps(r) + "\n" for r in rows)
    c = config["config"]
    plot_curve(rows, os.path.join(args.out, "eval_curve.png"),
               f"{c['algo']} {c['task']} ({config['seeds']} seeds, merged runs)", args.baseline)
    steps = max(r["env_steps"] for r in rows)
    print(f"merged {len(args.run_dirs)} runs, seeds {config['seed_list']}, {len(rows)} rows up "
          f"to {steps:,.0f} environment steps, into {args.out}")
    return config


if __name__ == "__main__":
    main()
