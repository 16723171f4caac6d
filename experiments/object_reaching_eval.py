"""Object Reaching reference policies and figures.

    python -m experiments.object_reaching_eval [--episodes 200]
        [--out experiments/results/object_reaching_policies_<platform>.json]

Runs the scripted inverse-kinematics controller (``envs.object_reaching_scripted``) and a
uniformly random policy for ``--episodes`` episodes each (vmapped, one jitted ``lax.scan``,
no rendering), and records success (the target touched), failure (a distractor touched
first) and timeout rates with mean episode lengths. Also writes
``object_reaching_start_frames.png`` (start frames, VOYC top rows, BGYR bottom rows) and
``object_reaching_scripted_rollout.png`` (every frame of one scripted episode) next to the
JSON file.
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
import time

import jax
import numpy as np
from PIL import Image

import envs
from envs.object_reaching_scripted import rollout, scripted_policy, uniform_policy
from experiments.common import write_result

SCALE = 3  # figure pixels per observation pixel


def summarise(out) -> dict:
    success = np.asarray(out["success"])
    failure = np.asarray(out["touched_distractor"])
    length = np.asarray(out["length"])
    return {
        "episodes": int(success.size),
        "success_rate": float(success.mean()),
        "failure_rate": float(failure.mean()),
        "timeout_rate": float((~success & ~failure).mean()),
        "mean_length": float(length.mean()),
        "mean_length_successes": float(length[success].mean()) if success.any() else None,
        "mean_return": float(np.asarray(out["return"]).mean()),
    }


def grid(frames, columns: int) -> Image.Image:
    """Frames ``(n, h, w, 3)`` uint8 in rows of ``columns`` with 2-pixel white gaps."""
    frames = np.asarray(frames)
    n, h, w, _ = frames.shape
    rows = -(-n // columns)
    gap = 2
    canvas = np.full((rows * (h + gap) - gap, columns * (w + gap) - gap, 3), 255, np.uint8)
    for i, frame in enumerate(frames):
        r, c = divmod(i, columns)
        canvas[r * (h + gap):r * (h + gap) + h, c * (w + gap):c * (w + gap) + w] = frame
    image = Image.fromarray(canvas)
    return image.resize((image.width * SCALE, image.height * SCALE), Image.NEAREST)


def start_frames(columns: int, rows_per_scheme: int, seed: int):
    frames = []
    for task in ("ObjectReaching", "ObjectReachingBGYR"):
        env, params = envs.make(task)
        keys = jax.random.split(jax.random.key(seed), columns * rows_per_scheme)
        obs, _ = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
        frames.append(np.asarray(obs))
    return grid(np.concatenate(frames), columns)


def scripted_strip(env, params, seed: int, columns: int = 8):
    policy = scripted_policy(env)
    out = jax.jit(lambda key: rollout(env, params, policy, key, 1, keep_states=True))(
        jax.random.key(seed))
    length = int(out["length"][0])
    # states[t] is the state before step t; the episode's last state is states[length]
    # (after termination step_state keeps no auto-reset, so the history runs on).
    states = jax.tree.map(lambda x: x[: length + 1, 0], out["states"])
    frames = jax.jit(jax.vmap(env.render, in_axes=(0, None)))(states, params)
    return grid(frames, min(columns, length + 1)), length, bool(out["success"][0])


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="ObjectReaching")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None,
                        help="JSON file (default experiments/results/"
                             "object_reaching_policies_<platform>.json)")
    args = parser.parse_args(argv)

    device = jax.devices()[0]
    out_path = args.out or (f"experiments/results/object_reaching_policies_"
                            f"{device.platform}.json")
    results_dir = os.path.dirname(out_path) or "."
    env, params = envs.make(args.task)
    policies = {"scripted_ik": scripted_policy(env), "uniform_random": uniform_policy(env)}
    rows = {}
    for i, (name, policy) in enumerate(policies.items()):
        run = jax.jit(lambda key, policy=policy: rollout(env, params, policy, key,
                                                         args.episodes))
        t0 = time.perf_counter()
        out = jax.block_until_ready(run(jax.random.key(args.seed + i)))
        rows[name] = summarise(out) | {"seconds_with_compile": time.perf_counter() - t0}
        r = rows[name]
        print(f"{name:15s} success {r['success_rate']:.3f}  distractor {r['failure_rate']:.3f}"
              f"  timeout {r['timeout_rate']:.3f}  mean length {r['mean_length']:.1f}",
              flush=True)

    start = start_frames(columns=8, rows_per_scheme=2, seed=args.seed)
    start_path = os.path.join(results_dir, "object_reaching_start_frames.png")
    start.save(start_path)
    strip, length, success = scripted_strip(env, params, args.seed)
    strip_path = os.path.join(results_dir, "object_reaching_scripted_rollout.png")
    strip.save(strip_path)
    print(f"wrote {start_path} and {strip_path} ({length} steps, success {success})")

    result = {
        "benchmark": "object_reaching_reference_policies",
        "task": args.task,
        "max_steps": int(params.max_steps),
        "policies": rows,
        "scripted_controller": "damped least squares IK of finger_120 toward a waypoint above "
                               "the target cube, descending as it aligns "
                               "(envs/object_reaching_scripted.py)",
        "platform": device.platform,
        "device": getattr(device, "device_kind", device.platform),
        "jax": jax.__version__,
        "date": datetime.date.today().isoformat(),
        "command": " ".join(["python -m experiments.object_reaching_eval",
                             *(sys.argv[1:] if argv is None else argv)]),
        "figures": {"start_frames": start_path, "scripted_rollout": strip_path,
                    "scripted_rollout_steps": length, "scripted_rollout_success": success},
    }
    return write_result(result, out_path)


if __name__ == "__main__":
    main()
