"""Shapes2D throughput: environment steps per second, rendering included.

    python -m experiments.bench_envs [--task Navigation5x5] [--sizes 1 16 1024 16384]
                                     [--out experiments/results/bench_envs_<device>.json]

Each measurement is one jitted ``lax.scan`` of ``vmap(env.step)`` with uniformly random
actions and auto-reset. The scan carries every environment's latest observation, so each
step really writes all images (XLA cannot drop them); the ``+final_obs`` column also carries
``info["final_observation"]``, as a learner that bootstraps truncated episodes needs.
Compilation is excluded (one warm-up call); the figure is the median of ``--repeats`` runs.
The gymnasium rows step ``gymnasium.make_vec`` from Python with numpy actions.
"""

from __future__ import annotations

import argparse
import datetime
import platform
import sys
import time

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np

import envs
from experiments.common import time_call, write_result

AUTHORS_NUMPY_STEPS_PER_S = 3800  # the authors' numpy Shapes2D on one core of the dev CPU


def make_rollout(env, params, num_envs: int, steps: int, with_final_obs: bool):
    num_actions = env.action_space(params).n
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    reset = jax.vmap(env.reset, in_axes=(0, None))

    def run(key):
        key, k_reset = jax.random.split(key)
        obs, state = reset(jax.random.split(k_reset, num_envs), params)

        def body(carry, _):
            key, state, obs, final_obs, ret = carry
            key, k_act, k_step = jax.random.split(key, 3)
            actions = jax.random.randint(k_act, (num_envs,), 0, num_actions)
            obs, state, reward, _, _, info = step(
                jax.random.split(k_step, num_envs), state, actions, params
            )
            if with_final_obs:
                final_obs = info["final_observation"]
            return (key, state, obs, final_obs, ret + reward), None

        init = (key, state, obs, obs, jnp.zeros(num_envs))
        carry, _ = jax.lax.scan(body, init, None, length=steps)
        return carry[2:]

    return jax.jit(run)


def bench_jitted(task, sizes, target, repeats):
    env, params = envs.make(task)
    rows = []
    for n in sizes:
        steps = int(max(10, min(1000, target // n)))
        row = {"num_envs": n, "scan_steps": steps}
        for label, final in (("steps_per_s", False), ("steps_per_s_with_final_obs", True)):
            fn = make_rollout(env, params, n, steps, final)
            _, seconds = time_call(fn, jax.random.key(0), repeats=repeats)
            row[label] = n * steps / seconds
        rows.append(row)
        print(f"  jitted  {n:>7} envs: {row['steps_per_s']:>14,.0f} steps/s   "
              f"+final_obs {row['steps_per_s_with_final_obs']:>14,.0f}", flush=True)
    return rows


def bench_gym_vector(task, sizes, seconds_each=2.0):
    rows = []
    for n in sizes:
        vec = gymnasium.make_vec(f"roca/{task}-v0", num_envs=n)
        vec.reset(seed=0)
        rng = np.random.default_rng(0)
        nact = vec.single_action_space.n
        for _ in range(5):  # compile and warm up
            vec.step(rng.integers(0, nact, n))
        steps, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds_each:
            vec.step(rng.integers(0, nact, n))
            steps += 1
        rate = n * steps / (time.perf_counter() - t0)
        rows.append({"num_envs": n, "steps_per_s": rate})
        print(f"  gym vec {n:>7} envs: {rate:>14,.0f} steps/s", flush=True)
    return rows


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="Navigation5x5")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 16, 1024, 16384])
    parser.add_argument("--gym-sizes", type=int, nargs="+", default=[1, 16, 1024])
    parser.add_argument("--target-steps", type=float, default=2e6,
                        help="environment steps per timed call (scan length = this / envs)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=None, help="JSON file for the results")
    args = parser.parse_args(argv)

    device = jax.devices()[0]
    kind = getattr(device, "device_kind", device.platform)
    print(f"Shapes2D {args.task} on {device.platform} ({kind}), jax {jax.__version__}")
    jitted = bench_jitted(args.task, args.sizes, args.target_steps, args.repeats)
    gym_rows = bench_gym_vector(args.task, args.gym_sizes)
    best = max(r["steps_per_s"] for r in jitted)
    print(f"  best jitted: {best:,.0f} steps/s = {best / AUTHORS_NUMPY_STEPS_PER_S:,.0f}x the "
          f"authors' numpy env ({AUTHORS_NUMPY_STEPS_PER_S} steps/s on one dev-CPU core)")
    result = {
        "benchmark": "shapes2d_env_steps",
        "task": args.task,
        "platform": device.platform,
        "device": kind,
        "host": platform.processor() or platform.machine(),
        "cpu_count": __import__("os").cpu_count(),
        "jax": jax.__version__,
        "date": datetime.date.today().isoformat(),
        "command": "python -m experiments.bench_envs " + " ".join(sys.argv[1:] if argv is None
                                                                   else argv),
        "jitted": jitted,
        "gymnasium_vector": gym_rows,
        "best_steps_per_s": best,
    }
    return write_result(result, args.out)


if __name__ == "__main__":
    main()
