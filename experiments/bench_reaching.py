"""Object Reaching throughput: rendered environment steps per second.

    python -m experiments.bench_reaching [--sizes 16 1024 4096] [--supersample 2]
                                         [--breakdown] [--out bench_reaching_<device>.json]

Each environment step is 10 MJX physics steps under the PD controller plus the 64x64 camera
render (the observation). A measurement is one jitted ``lax.scan`` of ``vmap(env.step)``
(auto-reset included) with uniformly random actions over ``--sizes`` parallel worlds. The
scan carries every world's latest image, so XLA cannot skip the renders. Compilation is
excluded (one warm-up call, timed separately); the figure is the median of ``--repeats``
timed calls. ``--breakdown`` also times physics alone (``step_state``, no render) and the
render alone, each in its own scan.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys

import jax

import envs
from experiments.common import time_call, write_result

TARGET_STEPS_PER_S = 100_000  # the GPU goal at 4096 worlds


def make_rollout(env, params, num_envs: int, steps: int, mode: str):
    """A jitted ``run(key)`` that scans ``steps`` steps of ``num_envs`` worlds.

    ``mode``: ``"step"`` (physics + render, auto-reset), ``"physics"`` (``step_state`` only)
    or ``"render"`` (renders the reset states, moving the finger so frames differ).
    """
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    step_state = jax.vmap(env.step_state, in_axes=(0, 0, 0, None))
    render = jax.vmap(env.render, in_axes=(0, None))
    reset = jax.vmap(env.reset, in_axes=(0, None))
    space = env.action_space(params)

    def run(key):
        key, k_reset = jax.random.split(key)
        obs, state = reset(jax.random.split(k_reset, num_envs), params)

        def body(carry, _):
            key, state, obs = carry
            key, k_act, k_step = jax.random.split(key, 3)
            actions = jax.vmap(space.sample)(jax.random.split(k_act, num_envs))
            keys = jax.random.split(k_step, num_envs)
            if mode == "step":
                obs, state, *_ = step(keys, state, actions, params)
            elif mode == "physics":
                state, *_ = step_state(keys, state, actions, params)
            else:
                state = state.replace(qpos=state.qpos + 0.01 * actions)
                obs = render(state, params)
            return (key, state, obs), None

        (_, state, obs), _ = jax.lax.scan(body, (key, state, obs), None, length=steps)
        return obs, state.qpos

    return jax.jit(run)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="ObjectReaching")
    parser.add_argument("--sizes", type=int, nargs="+", default=[16, 1024, 4096])
    parser.add_argument("--supersample", type=int, default=None,
                        help="rays per pixel along each axis (default: the task's)")
    parser.add_argument("--target-steps", type=float, default=1e5,
                        help="environment steps per timed call (scan length = this / worlds, "
                             "clipped to [--min-scan, --max-scan])")
    parser.add_argument("--min-scan", type=int, default=5)
    parser.add_argument("--max-scan", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--breakdown", action="store_true",
                        help="also time physics alone and rendering alone")
    parser.add_argument("--out", default=None, help="JSON file for the results")
    args = parser.parse_args(argv)

    overrides = {} if args.supersample is None else {"supersample": args.supersample}
    env, params = envs.make(args.task, **overrides)
    load = os.getloadavg()[0]  # other processes sharing the host skew CPU figures
    device = jax.devices()[0]
    kind = getattr(device, "device_kind", device.platform)
    print(f"{args.task} on {device.platform} ({kind}), jax {jax.__version__}, "
          f"supersample {env.supersample}, {env.image_size}x{env.image_size}", flush=True)
    modes = ["step"] + (["physics", "render"] if args.breakdown else [])
    rows = []
    for n in args.sizes:
        steps = int(max(args.min_scan, min(args.max_scan, args.target_steps // n)))
        row = {"num_envs": n, "scan_steps": steps}
        for mode in modes:
            fn = make_rollout(env, params, n, steps, mode)
            first, seconds = time_call(fn, jax.random.key(0), repeats=args.repeats)
            label = "steps_per_s" if mode == "step" else f"{mode}_steps_per_s"
            row[label] = n * steps / seconds
            row[f"{mode}_compile_s"] = first - seconds
        rows.append(row)
        extra = "".join(f"   {m} {row[f'{m}_steps_per_s']:>12,.0f}" for m in modes[1:])
        print(f"  {n:>6} worlds x {steps:>3} steps: {row['steps_per_s']:>12,.0f} rendered "
              f"steps/s (compile {row['step_compile_s']:.1f} s){extra}", flush=True)
    result = {
        "benchmark": "object_reaching_rendered_env_steps",
        "task": args.task,
        "physics_steps_per_env_step": env.frame_skip,
        "image": [env.image_size, env.image_size, 3],
        "supersample": env.supersample,
        "platform": device.platform,
        "device": kind,
        "host": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_average_1min_at_start": load,
        "jax": jax.__version__,
        "date": datetime.date.today().isoformat(),
        "command": " ".join(["python -m experiments.bench_reaching",
                             *(sys.argv[1:] if argv is None else argv)]),
        "target_steps_per_s_at_4096": TARGET_STEPS_PER_S,
        "results": rows,
    }
    return write_result(result, args.out)


if __name__ == "__main__":
    main()
