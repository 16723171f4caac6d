"""Check that ``Shapes2D.render`` under ``jax.vmap`` (the Pallas kernel on NVIDIA GPUs) gives
the bytes of the XLA renderer, on random states of every Shapes2D task.

    python -m experiments.check_render_gpu [--envs 4096]

Prints the backend and, per task, whether the images are equal; exits 1 if any differ.
"""

from __future__ import annotations

import argparse
import sys

import jax
import numpy as np

import envs
from envs.shapes2d import BLANK, COLORS, _use_pallas

TASKS = ["Navigation3x3", "Navigation5x5", "PushingNoAgent5x5", "Navigation10x10",
         "Navigation5x5MultiShape", "Navigation5x5MultiColor"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=4096)
    args = parser.parse_args(argv)
    n = args.envs
    print(f"backend {jax.default_backend()}, device {jax.devices()[0].device_kind}")
    bad = 0
    for task in TASKS:
        env, params = envs.make(task)
        k1, k2, k3, k4 = jax.random.split(jax.random.key(0), 4)
        _, states = jax.vmap(env.reset_env, in_axes=(0, None))(jax.random.split(k1, n), params)
        states = states.replace(
            positions=jax.random.randint(k2, states.positions.shape, 0, env.width),
            active=jax.random.bernoulli(k3, 0.8, states.active.shape),
            shapes=jax.random.randint(k4, states.shapes.shape, 0, BLANK),
            colors=jax.numpy.asarray(COLORS)[jax.random.randint(k4, states.shapes.shape, 0, 8)],
        )
        got = np.asarray(jax.jit(jax.vmap(env.render))(states))
        want = np.asarray(jax.jit(jax.vmap(env.render_xla))(states))
        same = np.array_equal(got, want)
        bad += not same
        print(f"{task:26s} kernel={_use_pallas(env, n)!s:5s} equal={same} "
              f"differing pixels={int((got != want).any(-1).sum())}", flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
