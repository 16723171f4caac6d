"""``python -m roca_jax.train`` -- for now: a uniform-random-policy rollout of a task.

The ROCA trainer (issue 3 of the tracker) replaces this; until then the command evaluates the
uniform random policy, the baseline every learning curve is compared against.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

import envs
from roca_jax.evaluation import run_episodes, uniform_random_policy


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(
        prog="python -m roca_jax.train",
        description="Roll out the uniform random policy on a task and report its return "
        "(ROCA training is not implemented yet).",
    )
    parser.add_argument("--task", default="navigation5x5",
                        help=f"task name, case and '_' ignored; one of: "
                        f"{', '.join(envs.registered_names())}")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        name = envs.resolve_name(args.task)
    except ValueError as err:
        parser.error(str(err))
    if args.episodes < 1:
        parser.error(f"--episodes={args.episodes} must be at least 1")

    env, params = envs.make(name)
    fn = jax.jit(lambda key: run_episodes(env, params, uniform_random_policy(env, params), key,
                                          args.episodes))
    key = jax.random.key(args.seed)
    jax.block_until_ready(fn(key))
    t0 = time.perf_counter()
    out = jax.tree.map(np.asarray, jax.block_until_ready(fn(key)))
    seconds = time.perf_counter() - t0
    ret = out["return"]
    print(f"{name}: uniform random policy over {args.episodes} episodes (seed {args.seed})")
    print(f"  return  {ret.mean():+.3f} +- {ret.std():.3f}   (min {ret.min():+.2f}, "
          f"max {ret.max():+.2f})")
    print(f"  success {out['success'].mean():.3f}   mean length {out['length'].mean():.1f}")
    print(f"  {out['length'].sum() / seconds:,.0f} environment steps/s (jitted, "
          f"{jax.devices()[0].platform})")
    print("ROCA training is not implemented yet: this is the random-policy baseline.")
    return {"name": name, "return_mean": float(ret.mean()), "return_std": float(ret.std())}


if __name__ == "__main__":
    main()
