"""What one update and one training step of each ALGO compute, for planning GPU runs:

    python -m experiments.algo_cost [--task navigation5x5] [--preset paper]
        [--algos roca sac_slate ...] [--set FIELD=VALUE ...] [--out FILE.json]

For each ALGO it builds the trainer as ``roca_jax.train`` would (observations from slots, or
from pixels for the ALGOs that train their encoder online) and counts the matrix products'
and convolutions' floating-point operations of one ``Trainer.update`` and of one
``Trainer.train_step`` (act, step and render the environments, encode the new frames, store,
update) from their jaxprs (:func:`experiments.common.matmul_flops`). Nothing is run or
compiled, so the count takes seconds on any machine and holds for every backend; the
environments' reset-row encoding, a ``while_loop``, counts once, as in XLA's own count.

The ratio of two ALGOs' training-step counts says roughly how their loops' times compare
where the products dominate, as they do for ROCA from pixels on the GPU (the update is about
four fifths of a step there, session 31)."""

from __future__ import annotations

import argparse
import datetime
import sys

import jax

from experiments.common import matmul_flops, write_result
from roca_jax.cli import parse_overrides
from roca_jax.config import ALGOS, ALGOS_NOT_WIRED, PIXEL_ALGOS, make_config
from roca_jax.trainer import make_train

#: The issue-7 ablation figure's ALGOs, the default list.
ABLATION = ("roca", "sac_gnn_slate", "sac_wm_slate", "sac_slate", "sac_cnn", "roca_no_tuning",
            "roca_no_action_edge", "roca_no_action_node")


def count(task: str, preset: str, algo: str, **overrides) -> dict:
    """GFLOP in products of one update and one training step of ``algo`` (one seed)."""
    obs = "pixels" if algo in PIXEL_ALGOS else "slots"
    trainer = make_train(make_config(task, preset, algo=algo, **{"obs_mode": obs, **overrides}))
    runner = jax.eval_shape(trainer.init, jax.random.key(0), trainer.config)

    def update(ts, buffer, key):
        return trainer.update(ts, buffer, key, trainer.config)[0]

    def train_step(r):
        return trainer.train_step(r, trainer.config)[0]

    return {"obs": trainer.config.obs_mode,
            "updates_per_step": trainer.config.updates_per_step,
            "update_gflop": matmul_flops(update, runner.train, runner.buffer,
                                         jax.random.key(1)) / 1e9,
            "train_step_gflop": matmul_flops(train_step, runner, while_trips=1) / 1e9}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="navigation5x5")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--algos", nargs="+", default=list(ABLATION))
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    countable = [a for a in ALGOS if a not in ALGOS_NOT_WIRED and a != "ocrl"]
    for algo in args.algos:
        if algo not in countable:
            parser.error(f"--algos: {algo!r} is not an ALGO with a replay update; choose from "
                         f"{', '.join(countable)}")
    overrides = parse_overrides(args.set, parser.error)
    rows = {}
    for algo in args.algos:
        try:
            rows[algo] = count(args.task, args.preset, algo, **overrides)
        except ValueError as err:
            parser.error(str(err))
    base = rows.get("roca")
    for algo, row in rows.items():
        if base:
            row["train_step_vs_roca"] = row["train_step_gflop"] / base["train_step_gflop"]
        print(f"  {algo:20s} ({row['obs']:6s}) update {row['update_gflop']:8.1f} GFLOP, "
              f"training step {row['train_step_gflop']:8.1f} GFLOP"
              + (f" ({row['train_step_vs_roca']:.3f} of ROCA's)" if base else ""), flush=True)
    result = {"benchmark": "algo_cost", "jax": jax.__version__,
              "date": datetime.date.today().isoformat(),
              "command": "python -m experiments.algo_cost " + " ".join(
                  sys.argv[1:] if argv is None else argv),
              "task": args.task, "preset": args.preset, "overrides": overrides,
              "count": "matrix products and convolutions, from the jaxpr (matmul_flops)",
              "algos": rows}
    return write_result(result, args.out)


if __name__ == "__main__":
    main()
