"""ROCA update throughput at the paper's sizes, and whole-loop environment steps per second.

    python -m experiments.bench_updates [--seeds 1 8] [--dtypes float32 bfloat16]
        [--loop | --loop-only] [--obs state slots] [--repeats 3]
        [--out experiments/results/bench_updates_<device>.json]

One update = world-model, critic (all-actions discrete target), actor and temperature steps
on a replay batch, plus the Polyak targets: K=6 slots of 64 dims, 16 actions, batch 128,
hidden 512, three hidden layers (``--slots/--slot-dim/--actions/--batch`` change them).
FLOPs per update are its matrix products' and convolutions', counted from the jaxpr
(``experiments.common.matmul_flops``: the same on every backend); the floor is those FLOPs
over a measured large-matmul rate in the same dtype, and the table prints the ratio. XLA's
count of the compiled update is kept beside it (``xla_compiled_tflop_per_update``): on a GPU
it leaves out the products run by cuBLAS, so it is no floor there.
The whole loop (``run_chunk``: act, step, store, update, evaluate) is timed on Navigation5x5
with the paper preset, on ground-truth object vectors (``--obs state``) and/or from pixels
(``--obs slots``: render, frozen-SLATE encode, act, store, update).
"""

from __future__ import annotations

import argparse
import datetime
import sys

import jax
import jax.numpy as jnp

from experiments.common import cost_counts, matmul_flops, time_call, write_result
from roca_jax.cli import add_nondeterministic_argument, request_gpu_determinism
from roca_jax.config import make_config, stack_configs
from roca_jax.losses import Transition, make_models
from roca_jax.replay import ReplayBuffer
from roca_jax.trainer import Trainer, make_train


def matmul_rate(dtype) -> float:
    n = 8192 if jax.default_backend() != "cpu" else 1024
    a = jax.random.normal(jax.random.key(0), (n, n), dtype)
    b = jax.random.normal(jax.random.key(1), (n, n), dtype)
    f = jax.jit(lambda a, b: a @ b)
    return 2 * n**3 / time_call(f, a, b, repeats=5)[1]


def bench_updates(args, dtype_name: str, seeds: int, iters: int):
    base = make_train(make_config("Navigation5x5", "paper", compute_dtype=dtype_name,
                                  batch_size=args.batch, buffer_size=4096,
                                  prefill_steps=4096, total_steps=10**6))
    models = make_models(True, args.actions, dtype=base.models.transition.dtype)
    trainer = Trainer(config=base.config, env=base.env, env_params=base.env_params,
                      models=models, buffer=ReplayBuffer(4096, args.batch),
                      num_slots=args.slots, slot_dim=args.slot_dim)
    cfg = stack_configs([trainer.config] * seeds)

    def setup(key):
        k_ts, k_data = jax.random.split(key)
        ts = trainer.init_train_state(k_ts, trainer.config)
        ks = jax.random.split(k_data, 3)
        example = Transition(
            obs=jax.random.normal(ks[0], (4096, args.slots, args.slot_dim)),
            action=jax.random.randint(ks[1], (4096,), 0, args.actions),
            reward=jax.random.normal(ks[2], (4096,)),
            next_obs=jax.random.normal(ks[0], (4096, args.slots, args.slot_dim)) * 0.5,
            terminated=jnp.zeros((4096,)),
        )
        buf = trainer.buffer.init(jax.tree.map(lambda x: x[0], example))
        return ts, trainer.buffer.add(buf, example)

    keys = jax.vmap(jax.random.key)(jnp.arange(seeds))
    ts, buf = jax.jit(jax.vmap(setup))(keys)

    def many(ts, buf, key, cfg):
        def body(ts, k):
            return trainer.update(ts, buf, k, cfg)[0], None
        return jax.lax.scan(body, ts, jax.random.split(key, iters))[0]

    fn = jax.jit(jax.vmap(many))
    seconds = time_call(fn, ts, buf, keys, cfg, repeats=3)[1] / iters
    def single(ts, buf, key):
        return trainer.update(ts, buf, key, trainer.config)[0]

    one = jax.tree.map(lambda x: x[0], (ts, buf))
    xla = cost_counts(jax.jit(single).lower(*one, keys[0]).compile().cost_analysis())[0]
    return seconds, matmul_flops(single, *one, keys[0]), xla


def bench_loop(seeds: int, dtype_name: str, obs_mode: str = "state", repeats: int = 3,
               preset: str = "paper"):
    """Environment steps per second of ``run_chunk`` (100 vectorised steps of 16 envs, one
    update each, then the evaluation) with ``seeds`` vmapped. ``obs_mode="slots"`` renders
    every frame and encodes it with the task's frozen SLATE (``pretrained/slate``)."""
    trainer = make_train(make_config("Navigation5x5", preset, compute_dtype=dtype_name,
                                     eval_every=1600, total_steps=10**6, buffer_size=100_000,
                                     obs_mode=obs_mode))
    cfg = stack_configs([trainer.config] * seeds)
    keys = jax.vmap(jax.random.key)(jnp.arange(seeds))
    runner = jax.jit(jax.vmap(trainer.init))(keys, cfg)
    chunk = jax.jit(jax.vmap(trainer.run_chunk))
    seconds = time_call(lambda r: chunk(r, cfg)[1]["env_steps"], runner, repeats=repeats)[1]
    return trainer.config.iters_per_eval * trainer.config.num_envs * seeds / seconds


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--dtypes", nargs="+", default=["float32", "bfloat16"])
    parser.add_argument("--slots", type=int, default=6)
    parser.add_argument("--slot-dim", type=int, default=64)
    parser.add_argument("--actions", type=int, default=16)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--iters", type=int, default=20)
    parser.add_argument("--loop", action="store_true", help="also time the whole loop")
    parser.add_argument("--loop-only", action="store_true",
                        help="time only the whole loop (implies --loop)")
    parser.add_argument("--obs", nargs="+", default=["state"], choices=["state", "slots"],
                        help="observations of the whole-loop timing: ground-truth object "
                        "vectors and/or frozen-SLATE slots from rendered frames")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per loop figure")
    parser.add_argument("--loop-preset", default="paper", choices=["paper", "quick"],
                        help="trainer preset of the whole-loop timing (quick: the CPU sizes, "
                        "where one paper-size update takes seconds)")
    parser.add_argument("--out", default=None)
    add_nondeterministic_argument(parser, benchmark=True)
    args = parser.parse_args(argv)
    deterministic = request_gpu_determinism(not args.nondeterministic)
    device = jax.devices()[0]
    kind = getattr(device, "device_kind", device.platform)
    print(f"ROCA update at K={args.slots}, D={args.slot_dim}, |A|={args.actions}, batch "
          f"{args.batch}, hidden 512 on {kind}, jax {jax.__version__}")
    rows = []
    for dtype_name in ([] if args.loop_only else args.dtypes):
        rate = matmul_rate(jnp.bfloat16 if dtype_name == "bfloat16" else jnp.float32)
        for seeds in args.seeds:
            seconds, flops, xla_flops = bench_updates(args, dtype_name, seeds, args.iters)
            floor = flops / rate
            row = {"dtype": dtype_name, "seeds": seeds, "ms_per_seed_update": 1e3 * seconds
                   / seeds, "updates_per_s": seeds / seconds, "tflop_per_update": flops / 1e12,
                   "xla_compiled_tflop_per_update": xla_flops / 1e12,
                   "matmul_tflops": rate / 1e12, "floor_ms": 1e3 * floor,
                   "ratio_to_floor": seconds / seeds / floor}
            rows.append(row)
            print(f"  {dtype_name:8s} {seeds} seed(s): {row['ms_per_seed_update']:8.2f} ms per "
                  f"seed-update ({row['updates_per_s']:7.1f} updates/s), "
                  f"{row['tflop_per_update']:.3f} TFLOP/update, floor {row['floor_ms']:.2f} ms "
                  f"at {row['matmul_tflops']:.1f} TFLOP/s -> {row['ratio_to_floor']:.1f}x floor",
                  flush=True)
    loop = []
    if args.loop or args.loop_only:
        for obs_mode in args.obs:
            for seeds in args.seeds:
                rate = bench_loop(seeds, args.dtypes[-1], obs_mode, args.repeats,
                                  args.loop_preset)
                loop.append({"seeds": seeds, "dtype": args.dtypes[-1], "obs": obs_mode,
                             "preset": args.loop_preset, "env_steps_per_s": rate})
                print(f"  whole loop, Navigation5x5 {obs_mode}, {args.loop_preset} preset, {seeds} "
                      f"seed(s): {rate:,.0f} env steps/s", flush=True)
    result = {"benchmark": "roca_update", "device": kind, "deterministic_gpu": deterministic,
              "jax": jax.__version__,
              "date": datetime.date.today().isoformat(),
              "command": "python -m experiments.bench_updates " + " ".join(
                  sys.argv[1:] if argv is None else argv),
              "updates": rows, "whole_loop": loop}
    return write_result(result, args.out)


if __name__ == "__main__":
    main()
