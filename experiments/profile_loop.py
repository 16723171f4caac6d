"""Where the time of ROCA's training loop goes, piece by piece, with seeds vmapped:

    python -m experiments.profile_loop [--task navigation5x5] [--preset paper] [--seeds 3]
        [--set FIELD=VALUE ...] [--iters 20] [--repeats 3] [--nondeterministic]
        [--out experiments/results/profile_loop_<device>.json]

From the state training starts from (``Trainer.init``: networks, prefilled buffer), each piece
is jitted and vmapped over the members, and run ``--iters`` times in a ``lax.scan`` (so that
one call's dispatch does not count):

- ``env``: the environments' step with rendering (``num_envs`` per member, random actions);
- ``encode``: the frozen SLATE on the ``num_envs`` frames every training step encodes (the
  finished step's; a step where episodes end also encodes their first frames,
  ``Trainer.first_slots``), slot attention started from the last slots; ``encode_2n`` on
  twice as many (whether the cost follows the rows or is fixed per call), and
  ``encode_bf16conv`` with bfloat16 convolutions (``--set slate_conv_dtype=bfloat16``);
- ``env_step``: the trainer's whole environment step (step, render, encode, store);
- ``update``: one agent update on a replay batch (``updates_per_step`` of them per step);
- ``train_step``: act, environment step and the updates, as the loop runs them;
- ``evaluate``: one evaluation (greedy and sampled episodes, encoded step by step), once.

It prints milliseconds per call, XLA's count of each call's floating-point operations
(GFLOP), the matrix products' and convolutions' share counted from the jaxpr (and what that
makes per second: how far a piece is from the card's matmul rate; on a GPU XLA's count leaves
the cuBLAS products out, so only this one is comparable across backends), and the bytes it
reads and writes before fusion (GB, and GB/s: an upper bound on what it asks of the memory;
XLA:CPU's fused update moves a fifth of it), and the
share of an evaluation interval (``iters_per_eval`` training steps and one evaluation) each
takes, and writes them as JSON. For ``update`` and ``train_step`` it also counts the
kernels of the compiled program (:func:`experiments.common.kernel_ops`: a loop's body once)
and the average time per kernel, which says whether launches and the gaps between them, more
than FLOPs or bytes, bound a piece. With ``--obs state``
(object vectors) there is no ``encode``.
"""

from __future__ import annotations

import argparse
import datetime
import sys

import jax
import jax.numpy as jnp

from experiments.common import cost_counts, kernel_ops, matmul_flops, time_call, write_result
from roca_jax import slate
from roca_jax.cli import add_nondeterministic_argument, parse_overrides, request_gpu_determinism
from roca_jax.config import make_config, stack_configs
from roca_jax.trainer import make_train


def scanned(fn, iters: int):
    """``carry -> carry`` applied ``iters`` times with per-iteration keys, vmapped over
    members and jitted with the carry donated, as the training loop's chunks are (so a
    replay buffer in it is updated in place, not copied per call):
    ``f(carry, keys [M], configs) -> carry``."""
    def run(carry, key, config):
        def body(c, k):
            return fn(c, k, config), None
        return jax.lax.scan(body, carry, jax.random.split(key, iters))[0]
    return jax.jit(jax.vmap(run), donate_argnums=0)


def time_chained(f, carry, repeats: int) -> float:
    """Median seconds of ``repeats`` calls ``carry = f(carry)`` after one untimed call (the
    compilation), each call fed the previous one's output (its donated input is gone); a
    copy of ``carry`` is used, so the caller's stays valid."""
    import statistics
    import time

    carry = jax.block_until_ready(f(jax.tree.map(jnp.copy, carry)))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        carry = jax.block_until_ready(f(carry))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


#: The pieces whose compiled programs' kernels are counted (a compilation each).
KERNEL_PIECES = ("update", "train_step")


def profile(trainer, seeds: int, iters: int,
            repeats: int) -> tuple[dict, dict, dict, dict, dict]:
    """``(milliseconds, GFLOP by XLA, GB accessed, GFLOP in products, kernels)`` per call of
    each piece (see the module docstring); kernels (:func:`experiments.common.kernel_ops`)
    for :data:`KERNEL_PIECES` only."""
    c = trainer.config
    configs = stack_configs([c] * seeds)
    keys = jax.vmap(jax.random.key)(jnp.arange(seeds))
    runner = jax.jit(jax.vmap(trainer.init))(keys, configs)
    n = c.num_envs

    def random_actions(k):
        space = trainer.env.action_space(trainer.env_params)
        return jax.vmap(space.sample)(jax.random.split(k, n))

    def env_only(carry, k, config):
        del config
        state, _ = carry
        k_act, k_step = jax.random.split(k)
        step = jax.vmap(trainer.env.step, in_axes=(0, 0, 0, None))
        obs, state = step(jax.random.split(k_step, n), state, random_actions(k_act),
                          trainer.env_params)[:2]
        return state, obs  # the observations are carried, so the rendering is not dropped

    def env_step(r, k, config):
        del config
        k_act, k_step = jax.random.split(k)
        return trainer.env_step(r, random_actions(k_act), k_step)[0]

    def update(carry, k, config):
        ts, buffer = carry
        return trainer.update(ts, buffer, k, config)[0], buffer

    def train_step(r, k, config):
        return trainer.train_step(r.replace(key=k), config)[0]

    obs_shape = jax.eval_shape(lambda c, k: env_only((c, None), k, None)[1],
                               jax.tree.map(lambda x: x[0], runner.env_state), keys[0])
    obs = jnp.zeros((seeds, *obs_shape.shape), obs_shape.dtype)
    pieces = {"env": (env_only, (runner.env_state, obs))}
    if trainer.pixels:
        frames = jax.vmap(lambda s: jax.vmap(trainer.env.render, in_axes=(0, None))(
            s, trainer.env_params))(runner.env_state)
        slots = runner.slots

        def encode(state, k, config):
            del k, config
            s, f = state
            return trainer.encode_frames(f, s), f  # the next call starts from these slots
        pieces["encode"] = (encode, (slots, frames))
        double = (jnp.concatenate([slots, slots], axis=1),
                  jnp.concatenate([frames, frames], axis=1))
        pieces["encode_2n"] = (encode, double)  # twice the rows: does the cost follow them?
        bf16 = trainer.encoder.config.replace(conv_dtype="bfloat16")

        def encode_bf16(state, k, config):
            del k, config
            s, f = state
            return slate.encode(trainer._slate_params(), f, None, s, config=bf16), f
        pieces["encode_bf16conv"] = (encode_bf16, (slots, frames))
    pieces.update(env_step=(env_step, runner), update=(update, (runner.train, runner.buffer)),
                  train_step=(train_step, runner))
    out, gflop, gbytes, mm, kernels = {}, {}, {}, {}, {}
    fused = "unfused" if cost_source() == "lowered" else "fused"
    for name, (fn, carry) in pieces.items():
        # One compilation serves both the kernel count and, where the lowered program has
        # no count, XLA's cost.
        compiled = (jax.jit(jax.vmap(fn)).lower(carry, keys, configs).compile()
                    if name in KERNEL_PIECES else None)
        gflop[name], gbytes[name] = call_cost(jax.vmap(fn), carry, keys, configs,
                                              compiled=compiled)
        mm[name] = products_gflop(jax.vmap(fn), carry, keys, configs)
        f = scanned(fn, iters)
        seconds = time_chained(lambda x, f=f: f(x, keys, configs), carry, repeats)
        out[name] = 1e3 * seconds / iters
        print(f"  {name:15s} {out[name]:9.3f} ms per call, {gflop[name]:8.1f} GFLOP by XLA, "
              f"{mm[name]:8.1f} in products ({mm[name] / out[name]:6.2f} TFLOP/s), "
              f"{gbytes[name]:8.2f} GB {fused} (at most {gbytes[name] / out[name] * 1e3:7.1f} "
              "GB/s)", flush=True)
        if name in KERNEL_PIECES:
            kernels[name] = kernel_ops(compiled.as_text())
            top = ", ".join(f"{k} {v}" for k, v in kernels[name].items() if k != "total")
            print(f"  {'':15s} {kernels[name]['total']} kernels in the compiled program, "
                  f"{1e3 * out[name] / kernels[name]['total']:.1f} us each on average "
                  f"({top})", flush=True)
    evaluate = jax.vmap(lambda r, k: trainer.evaluate(trainer.policy_params(r.train), k))
    gflop["evaluate"], gbytes["evaluate"] = call_cost(evaluate, runner, keys)
    mm["evaluate"] = products_gflop(evaluate, runner, keys)
    evaluate_jit = jax.jit(evaluate)
    seconds = time_call(lambda r: evaluate_jit(r, keys), runner, repeats=repeats)[1]
    out["evaluate"] = 1e3 * seconds
    print(f"  {'evaluate':15s} {out['evaluate']:9.3f} ms per call, {gflop['evaluate']:8.1f} "
          f"GFLOP by XLA ({mm['evaluate']:.1f} in products) and {gbytes['evaluate']:.2f} GB "
          f"{fused} in a loop step", flush=True)
    return out, gflop, gbytes, mm, kernels


def products_gflop(fn, *args) -> float:
    """GFLOP of the matrix products and convolutions of one call, from its jaxpr
    (:func:`experiments.common.matmul_flops`), the count that holds on every backend: XLA's
    count of a compiled GPU program leaves out what cuBLAS and cuDNN run. A ``while_loop``'s
    body counts once, as in XLA's count (:func:`call_cost`)."""
    return matmul_flops(fn, *args, while_trips=1) / 1e9


def call_cost(fn, *args, compiled=None) -> tuple[float, float]:
    """XLA's count of the floating-point operations (GFLOP) and of the bytes read and
    written (GB) of one call of ``fn``, from the lowered program, before optimisation and
    fusion, nothing compiled (so the bytes are an upper bound on what the fused program
    moves). A loop's body counts once: for ``env_step`` one chunk of the reset rows'
    encoding (``reset_encode_rows``), for ``train_step`` one update whatever
    ``updates_per_step`` is (the paper presets have 1), for ``evaluate`` one step of its
    episodes.

    The GPU backend gives no count for a lowered program (session 29's H100 profile came back
    all NaN), so there the count is taken from the compiled program: the same operations
    after optimisation, and the bytes after fusion, which are no longer an upper bound but
    what the fused kernels move by XLA's model. ``cost_source`` in the result says which.
    ``compiled``: the same program already compiled, so that it is not compiled again."""
    lowered = jax.jit(fn).lower(*args)
    flops, nbytes = cost_counts(lowered.cost_analysis())
    if flops != flops:  # NaN: the lowered program carries no count on this backend
        compiled = lowered.compile() if compiled is None else compiled
        flops, nbytes = cost_counts(compiled.cost_analysis())
    return flops / 1e9, nbytes / 1e9


def cost_source() -> str:
    """Where :func:`call_cost` counts on the default backend: "lowered" (before fusion) on the
    CPU, "compiled" (after it) where the lowered program has no count."""
    flops, _ = cost_counts(jax.jit(lambda x: x @ x).lower(jax.numpy.ones((4, 4))).cost_analysis())
    return "lowered" if flops == flops else "compiled"


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="navigation5x5")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--obs", default="slots", choices=["state", "slots"])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    parser.add_argument("--iters", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=None)
    add_nondeterministic_argument(parser, benchmark=True)
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.iters < 1 or args.repeats < 1:
        parser.error(f"--seeds={args.seeds}, --iters={args.iters} and --repeats="
                     f"{args.repeats} must each be at least 1")
    deterministic = request_gpu_determinism(not args.nondeterministic)
    overrides = parse_overrides(args.set, parser.error)
    try:
        trainer = make_train(make_config(args.task, args.preset, obs_mode=args.obs,
                                         **overrides))
    except ValueError as err:
        parser.error(str(err))
    c = trainer.config
    device = jax.devices()[0]
    kind = getattr(device, "device_kind", device.platform)
    print(f"{c.task} ({args.obs}), {args.preset} preset, {args.seeds} seed(s), {c.num_envs} "
          f"envs, batch {c.batch_size}, {c.updates_per_step} update(s) per step, on {kind}, "
          f"jax {jax.__version__}")
    ms, gflop, gbytes, products, kernels = profile(trainer, args.seeds, args.iters,
                                                   args.repeats)
    interval = c.iters_per_eval * ms["train_step"] + ms["evaluate"]
    shares = {"train_steps": c.iters_per_eval * ms["train_step"] / interval,
              "evaluate": ms["evaluate"] / interval}
    steps_per_s = c.iters_per_eval * c.num_envs * args.seeds / (interval / 1e3)
    print(f"  one evaluation interval ({c.iters_per_eval} steps + evaluation): "
          f"{interval / 1e3:.2f} s, evaluation {100 * shares['evaluate']:.1f}%, "
          f"{steps_per_s:,.0f} env steps/s for the {args.seeds} seed(s) together")
    result = {"benchmark": "profile_loop", "device": kind, "deterministic_gpu": deterministic,
              "jax": jax.__version__, "date": datetime.date.today().isoformat(),
              "command": "python -m experiments.profile_loop " + " ".join(
                  sys.argv[1:] if argv is None else argv),
              "task": c.task, "obs": args.obs, "preset": args.preset, "seeds": args.seeds,
              "overrides": overrides, "ms_per_call": ms, "gflop_per_call": gflop,
              "products_gflop_per_call": products, "kernels_per_call": kernels,
              "gb_accessed_unfused_per_call": gbytes, "cost_source": cost_source(),
              "iters_per_eval": c.iters_per_eval, "interval_s": interval / 1e3,
              "shares": shares, "env_steps_per_s": steps_per_s}
    return write_result(result, args.out)


if __name__ == "__main__":
    main()
