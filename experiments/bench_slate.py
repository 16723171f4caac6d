"""SLATE pre-training throughput: optimizer steps per second per batch size.

    python -m experiments.bench_slate [--task navigation5x5] [--preset paper|quick]
        [--batch-sizes 32 64 128] [--calls 5] [--precision default bfloat16]
        [--seeds 1 4] [--members-by vmap map]
        [--set field=value] [--out experiments/results/bench_slate_<device>.json]
    python -m experiments.bench_slate --products-only [--preset paper] [--batch-sizes 32]

Each measurement times compiled :meth:`roca_jax.pretrain.Pretrainer.train_chunk` calls
(``steps_per_call`` steps in one ``lax.scan`` on accelerators, one call per step on the CPU)
on start frames of the task's environment, after one warm-up call that compiles. It reports
steps/s and frames/s (steps x batch, per member), the median of ``--calls`` calls;
``--seeds N`` steps N members in one program as a pre-training sweep does, batched
(``--members-by vmap``) or one after another (``map``). Each row also gives the matrix
products and convolutions of one member's step, counted from the jaxpr
(``products_gflop_per_step``, :func:`experiments.common.matmul_flops`), and the rate they
run at (``products_tflop_per_s``, every member's steps counted), to hold against the card's
matmul peak. ``--products-only`` times nothing: it prints and writes those products per
module (:func:`experiments.common.matmul_flops_by_scope`), which any machine counts the same
in seconds. ``--precision`` runs the
same program under ``jax.default_matmul_precision`` (``default``: XLA's choice for float32,
TF32 on recent NVIDIA cards; ``bfloat16``: one bf16 pass, ``float32``: full precision).
"""

from __future__ import annotations

import argparse
import datetime
import platform
import statistics
import sys
import time

import jax
import numpy as np

import envs
from experiments.common import matmul_flops, matmul_flops_by_scope, write_result
from roca_jax.cli import (
    add_nondeterministic_argument,
    default_preset,
    parse_overrides,
    request_gpu_determinism,
)
from roca_jax.pretrain import MEMBERS_BY, Pretrainer
from roca_jax.slate import make_slate_config


def start_frames(task: str, count: int, seed: int = 0) -> np.ndarray:
    """uint8 ``[count, H, W, 3]``: rendered start states of ``count`` environments."""
    env, params = envs.make(task)
    keys = jax.random.split(jax.random.key(seed), count)
    obs, _ = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    return np.asarray(obs)


def bench(config, frames: np.ndarray, calls: int, seeds: int = 1,
          members_by: str = "vmap") -> dict:
    members = (tuple(config.replace(seed=config.seed + i) for i in range(seeds)) if seeds > 1
               else None)
    trainer = Pretrainer(config, members, members_by)
    state = trainer.init()
    s, b = config.steps_per_call, config.batch_size
    rng = np.random.default_rng(0)
    chunk = frames[rng.integers(0, len(frames), s * b)].reshape(s, b, *frames.shape[1:])
    t0 = time.perf_counter()
    state, metrics = trainer.train_chunk(state, chunk)
    jax.block_until_ready(metrics)
    first = time.perf_counter() - t0
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        state, metrics = trainer.train_chunk(state, chunk)
        jax.block_until_ready(metrics)
        times.append(time.perf_counter() - t0)
    if not np.all(np.isfinite(np.asarray(metrics["loss"]))):
        raise SystemExit(f"non-finite loss at batch {b}")
    seconds = statistics.median(times)
    # One member's step (a sweep's members have the same shapes), counted from its jaxpr:
    # shapes suffice, so no second state is allocated.
    single = Pretrainer(config)
    products = matmul_flops(single.step, jax.eval_shape(single.init), chunk[0])
    return {"batch_size": b, "seeds": seeds,
            **({"members_by": members_by} if seeds > 1 else {}),
            "steps_per_call": s, "first_call_s": first,
            "steps_per_s": s / seconds, "frames_per_s": s * b / seconds,
            "products_gflop_per_step": products / 1e9,
            "products_tflop_per_s": products * seeds * s / seconds / 1e12,
            "final_loss": np.asarray(metrics["loss"])[-1].tolist()}


def products_by_module(args, overrides: dict, task: str) -> dict:
    """``--products-only``: one step's products per module for each batch size, no timing."""
    rows = []
    for b in args.batch_sizes:
        config = make_slate_config(args.task, args.preset, **{**overrides, "batch_size": b})
        trainer = Pretrainer(config)
        frames = np.zeros((b, config.resolution, config.resolution, 3), np.uint8)
        scopes = matmul_flops_by_scope(trainer.step, jax.eval_shape(trainer.init), frames)
        total = sum(scopes.values())
        print(f"SLATE {config.task} ({args.preset}), batch {b}: {total / 1e9:.2f} GFLOP of "
              "matrix products per step")
        for name, flops in list(scopes.items())[:12]:
            print(f"  {flops / 1e9:9.2f} GFLOP {100 * flops / total:5.1f}%  {name}")
        rows.append({"batch_size": b, "products_gflop_per_step": total / 1e9,
                     "by_module_gflop": {k: v / 1e9 for k, v in scopes.items()}})
    result = {"benchmark": "slate_pretrain_products", "task": task, "preset": args.preset,
              "overrides": overrides,
              "jax": jax.__version__, "date": datetime.date.today().isoformat(),
              "command": " ".join(sys.argv), "rows": rows}
    return write_result(result, args.out)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="navigation5x5")
    parser.add_argument("--preset", default=None, choices=["paper", "quick"],
                        help="SLATE sizes (default: quick on a CPU, paper on an accelerator)")
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[32, 64, 128])
    parser.add_argument("--calls", type=int, default=5)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1],
                        help="members in one program (pre-training sweeps, --seeds of the "
                        "pretrain command line); steps/s counts steps of every member at once")
    parser.add_argument("--members-by", nargs="+", default=["vmap"], choices=MEMBERS_BY,
                        help="how the program steps several members (each is measured)")
    parser.add_argument("--precision", nargs="+", default=["default"],
                        choices=["default", "bfloat16", "tensorfloat32", "float32"])
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    parser.add_argument("--products-only", action="store_true",
                        help="count one step's matrix products per module and time nothing")
    parser.add_argument("--out", default=None, help="JSON file for the results")
    add_nondeterministic_argument(parser, benchmark=True)
    args = parser.parse_args(argv)
    deterministic = request_gpu_determinism(not args.nondeterministic)

    def error(message):
        raise SystemExit(f"error: {message}")

    overrides = parse_overrides(args.set, error)
    args.preset = default_preset(args.preset)
    base = make_slate_config(args.task, args.preset, **overrides)
    if args.products_only:
        return products_by_module(args, overrides, base.task)
    frames = start_frames(base.task, 1024)
    device = jax.devices()[0].device_kind
    print(f"SLATE {base.task} ({args.preset}) on {device}: {base.num_slots} slots x "
          f"{base.slot_size}, resolution {base.resolution}, {base.steps_per_call} steps per "
          "call", flush=True)
    rows = []
    for precision in args.precision:
        for seeds, by in [(n, by) for n in args.seeds
                          for by in (args.members_by if n > 1 else ["vmap"])]:
            for b in args.batch_sizes:
                config = make_slate_config(args.task, args.preset,
                                           **{**overrides, "batch_size": b})
                with jax.default_matmul_precision(None if precision == "default"
                                                  else precision):
                    row = bench(config, frames, args.calls, seeds, by)
                row["precision"] = precision
                rows.append(row)
                print(f"  {precision:>13} seeds {seeds}{f' ({by})' if seeds > 1 else ''} "
                      f"batch {b:>4}: {row['steps_per_s']:8.1f} steps/s "
                      f"{row['frames_per_s']:10.0f} frames/s, products "
                      f"{row['products_gflop_per_step']:.1f} GFLOP/step at "
                      f"{row['products_tflop_per_s']:.2f} TFLOP/s (first call "
                      f"{row['first_call_s']:.1f} s)", flush=True)
    result = {"benchmark": "slate_pretrain", "task": base.task, "preset": args.preset,
              "overrides": overrides, "device": device, "backend": jax.default_backend(),
              "deterministic_gpu": deterministic,
              "jax": jax.__version__, "python": platform.python_version(),
              "date": datetime.date.today().isoformat(), "command": " ".join(sys.argv),
              "rows": rows}
    return write_result(result, args.out)


if __name__ == "__main__":
    main()
