"""What the decoder's one-hot token lookup costs in one SLATE pre-training step, against the
gather lookup (``nn.Embed``) it replaced in session 29:

    python -m experiments.slate_embed_cost [--task navigation5x5] [--preset paper]
        [--calls 3] [--set FIELD=VALUE ...] [--out FILE.json]

For each lookup it compiles :meth:`roca_jax.pretrain.Pretrainer.step` on a batch of blank
frames and reports the matrix products and convolutions of the step counted from its jaxpr
(``products_gflop``, :func:`experiments.common.matmul_flops`: the same on every backend),
XLA's count of the compiled program (GFLOP, GB accessed: on a GPU it leaves out what cuBLAS
and cuDNN compute, so only the CPU's is whole) and the median wall time of ``--calls`` steps
on the default device. ``slate.OneHotEmbed`` multiplies the
tokens' one-hot rows with the table, so its cost grows with the vocabulary: 32 tokens for
Shapes2D, 4,096 for Object Reaching. ``nn.Embed`` itself is swapped in for the gather
measurement only (the module's attribute, restored afterwards)."""

from __future__ import annotations

import argparse
import datetime
import sys

import flax.linen as nn
import jax
import jax.numpy as jnp

import envs
from experiments.common import cost_counts, matmul_flops, time_call, write_result
from roca_jax import slate
from roca_jax.cli import parse_overrides
from roca_jax.pretrain import Pretrainer


def measure(config, calls: int) -> dict:
    trainer = Pretrainer(config)
    state = trainer.init()
    frames = jnp.zeros((config.batch_size, config.resolution, config.resolution, 3), jnp.uint8)
    step = jax.jit(trainer.step)
    flops, nbytes = cost_counts(step.lower(state, frames).compile().cost_analysis())
    products = matmul_flops(trainer.step, state, frames)
    seconds = time_call(step, state, frames, repeats=calls)[1]
    return {"products_gflop": products / 1e9, "gflop": flops / 1e9,
            "gb_accessed": nbytes / 1e9, "ms_per_step": 1e3 * seconds}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="navigation5x5")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--calls", type=int, default=3)
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="a SlateConfig field over the preset's (repeatable)")
    parser.add_argument("--out")
    args = parser.parse_args(argv)
    overrides = parse_overrides(args.set, parser.error)
    config = slate.make_slate_config(args.task, args.preset, **overrides)
    rows = {"onehot": measure(config, args.calls)}
    original = slate.OneHotEmbed
    slate.OneHotEmbed = nn.Embed  # the same fields, parameter name and initialisation
    try:
        rows["gather"] = measure(config, args.calls)
    finally:
        slate.OneHotEmbed = original
    for name, row in rows.items():
        print(f"{name:7s} products {row['products_gflop']:9.2f} GFLOP, XLA's count "
              f"{row['gflop']:9.2f} GFLOP {row['gb_accessed']:7.2f} GB "
              f"{row['ms_per_step']:10.1f} ms per step", flush=True)
    result = {"benchmark": "slate_embed_cost", "device": jax.devices()[0].device_kind,
              "jax": jax.__version__, "date": datetime.date.today().isoformat(),
              "command": "python -m experiments.slate_embed_cost " + " ".join(
                  sys.argv[1:] if argv is None else argv),
              "task": envs.resolve_name(args.task),
              "preset": args.preset, "overrides": overrides, "vocab_size": config.vocab_size,
              "batch_size": config.batch_size, "calls": args.calls, "lookups": rows}
    return write_result(result, args.out)


if __name__ == "__main__":
    main()
