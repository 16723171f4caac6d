"""Where an Object Reaching policy's finger goes when it fails.

    python -m experiments.reaching_failures --run-dir RUN [--episodes 30] [--seed 0]
        [--checkpoint] [--out FILE.json]

Replays a finished Object Reaching run's saved policies (``RUN/policy``, or the newest
checkpoint's with ``--checkpoint``) greedily, observed as in training and evaluation (frozen
SLATE slots pre-initialised step to step, or object vectors), and records every step's
fingertip-to-cube touch distances (``mean |tip - centre|`` over x, y, z, the quantity the
touch rule compares with ``touch_threshold``), joint angles and actions. Per member it
reports how the episodes end (target touched, distractor touched, time-out) and, split by
that outcome:

- ``target_distance_min`` / ``target_distance_final``: the closest the tip came to the
  target and where it ended, in metres (the touch threshold is 0.021);
- ``target_distance_min_at``: when that closest approach came, as a share of the episode;
- ``distractor_distance_min`` / ``distractor_distance_final``: the same for the nearest
  distractor;
- ``closest_cube_is_target_final``: whether the cube nearest the tip at the end is the
  target (a time-out beside a distractor is the wrong cube; beside the target, a near miss);
- ``joint_motion_last_20``: the mean absolute joint change per step over the last 20 steps
  (a finger that has stopped moving is near 0);
- ``action_saturated``: the share of action components at the bounds (``|a| > 0.98``);
- ``action_change_last_20``: the mean absolute change of the action per step over the last
  20 steps.

The numbers answer whether a collapsed policy hovers next to the target (a precision
failure), parks beside a distractor (the wrong object) or sits somewhere else.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

from roca_jax.cli import finite_or_none, read_run_config
from roca_jax.config import TrainConfig

LAST = 20  # the closing window, in steps


def parse_args(argv=None):
    parser = argparse.ArgumentParser(prog="python -m experiments.reaching_failures",
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run-dir", required=True, help="an Object Reaching run folder")
    parser.add_argument("--episodes", type=int, default=30, help="greedy episodes per member")
    parser.add_argument("--seed", type=int, default=0, help="seed of the episodes")
    parser.add_argument("--checkpoint", action="store_true",
                        help="the newest training checkpoint's policies, not RUN/policy")
    parser.add_argument("--out", default=None, help="JSON file for the results")
    return parser.parse_args(argv)


def trace(trainer, actor_params, key: jax.Array, num_episodes: int) -> dict[str, jax.Array]:
    """``max_steps`` greedy steps of ``num_episodes`` episodes without automatic resets:
    per step ``[T, n, ...]`` the touch distances to the four cubes, joint angles, actions
    and whether the episode was still running before the step (``alive``), and per episode
    ``target [n]``. Steps after an episode's end keep simulating and are masked out."""
    env, params = trainer.env, trainer.env_params
    steps = int(params.max_steps)
    k_reset, k_first, k_run = jax.random.split(key, 3)
    state = jax.vmap(env.reset_state, in_axes=(0, None))(
        jax.random.split(k_reset, num_episodes), params)
    features = jax.vmap(env.object_features, in_axes=(0, None))
    render = jax.vmap(env.observation, in_axes=(0, None))

    def observe(k, state, previous):
        if not trainer.pixels:
            return features(state, params)
        return trainer.observe(k, render(state, params), previous)

    def body(carry, k):
        state, memory, done = carry
        k_act, k_env, k_obs = jax.random.split(k, 3)
        action = trainer.act(actor_params, memory, k_act, greedy=True)
        new, _, terminated, truncated, info = jax.vmap(
            env.step_state, in_axes=(0, 0, 0, None))(
            jax.random.split(k_env, num_episodes), state, action, params)
        record = {"alive": ~done, "action": action, "qpos": new.qpos,
                  "distance": jax.vmap(env.touch_distances)(new),
                  "success": info["is_success"], "distractor": info["touched_distractor"]}
        done = done | terminated | truncated
        return (new, observe(k_obs, new, memory), done), record

    init = (state, observe(k_first, state, None), jnp.zeros(num_episodes, bool))
    _, records = jax.lax.scan(body, init, jax.random.split(k_run, steps))
    records["target"] = state.target
    return records


def summarise(records: dict[str, np.ndarray], threshold: float) -> dict:
    """Per-outcome means of the numbers the module docstring names."""
    alive = records["alive"]  # [T, n]
    n = alive.shape[1]
    length = alive.sum(axis=0)
    target = records["target"]
    rows = np.arange(n)
    d_target = records["distance"][:, rows, target]  # [T, n]
    masked = np.where(alive, d_target, np.inf)
    success = (records["success"] & alive).any(axis=0)
    distractor = (records["distractor"] & alive).any(axis=0)
    last = length - 1
    final_distances = records["distance"][last, rows]  # [n, 4]
    qpos, action = records["qpos"], records["action"]
    motion, change, saturated = np.zeros(n), np.zeros(n), np.zeros(n)
    for e in range(n):
        lo = max(int(last[e]) - LAST, 0)
        window = slice(lo, int(last[e]) + 1)
        motion[e] = np.abs(np.diff(qpos[window, e], axis=0)).mean() if last[e] > lo else 0.0
        change[e] = np.abs(np.diff(action[window, e], axis=0)).mean() if last[e] > lo else 0.0
        saturated[e] = (np.abs(action[: int(length[e]), e]) > 0.98).mean()
    cubes = records["distance"].shape[-1]
    others = np.where(np.arange(cubes)[None, :] == target[:, None], np.inf, 1.0)  # [n, cubes]
    d_distractor = (records["distance"] * others[None]).min(axis=-1)  # [T, n], nearest one
    per_episode = {
        "target_distance_min": masked.min(axis=0),
        "target_distance_min_at": masked.argmin(axis=0) / np.maximum(length, 1),
        "target_distance_final": d_target[last, rows],
        "distractor_distance_min": np.where(alive, d_distractor, np.inf).min(axis=0),
        "distractor_distance_final": d_distractor[last, rows],
        "closest_cube_is_target_final": (final_distances.argmin(axis=-1) == target),
        "joint_motion_last_20": motion,
        "action_change_last_20": change,
        "action_saturated": saturated,
        "length": length,
    }
    outcome = np.where(success, "target", np.where(distractor, "distractor", "timeout"))
    out = {"episodes": n, "touch_threshold": threshold,
           "share": {name: float((outcome == name).mean())
                     for name in ("target", "distractor", "timeout")},
           "by_outcome": {}}
    for name in ("target", "distractor", "timeout"):
        pick = outcome == name
        if not pick.any():
            continue
        out["by_outcome"][name] = {
            "episodes": int(pick.sum()),
            **{k: float(np.mean(v[pick])) for k, v in per_episode.items()},
            "target_distance_min_quartiles": [
                float(q) for q in np.quantile(per_episode["target_distance_min"][pick],
                                              [0.25, 0.5, 0.75])],
        }
    return out


def main(argv=None) -> dict:
    args = parse_args(argv)

    def error(message):
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(2)

    if args.episodes < 1:
        error(f"--episodes={args.episodes} must be at least 1")
    if not os.path.exists(os.path.join(args.run_dir, "config.json")):
        error(f"--run-dir {args.run_dir!r} is not a training run: it has no config.json")
    from roca_jax.evaluate import restore_run, slate_folder
    from roca_jax.trainer import prepare

    try:
        saved = read_run_config(args.run_dir)
        config = TrainConfig.from_json(json.dumps(saved["config"]))
        if not config.task.startswith("ObjectReaching"):
            error(f"the run's task is {config.task}: this replays Object Reaching runs only")
        if config.algo == "ocrl" or config.obs_mode == "pixels":
            error(f"ALGO {config.algo} with obs {config.obs_mode}: this replays the slot and "
                  "object-vector ALGOs (not ocrl or the raw-pixel ones)")
        config, env, env_params = prepare(config)
        trainer, policies, step, member_seeds, points = restore_run(
            saved, config, env, env_params, slate_folder(saved, config, None), args.run_dir,
            args.checkpoint)
    except (ValueError, FileNotFoundError) as err:
        error(str(err))
    members = len(member_seeds)
    keys = jax.random.split(jax.random.key(args.seed), members)
    run = jax.jit(jax.vmap(lambda p, k: trace(trainer, p, k, args.episodes)))
    records = jax.tree.map(np.asarray, run(policies, keys))
    threshold = float(env_params.touch_threshold)
    rows = []
    for m in range(members):
        summary = summarise(jax.tree.map(lambda a, m=m: a[m], records), threshold)
        rows.append({"member": m, "seed": member_seeds[m], **points[m], **summary})
        label = "".join(f" {k}={v:g}" for k, v in points[m].items())
        print(f"seed {member_seeds[m]}{label}: " + ", ".join(
            f"{k} {v:.2f}" for k, v in summary["share"].items()))
        for name, part in summary["by_outcome"].items():
            print(f"  {name:10s} {part['episodes']:3d} episodes: closest to the target "
                  f"{part['target_distance_min']:.3f} m (quartiles "
                  + " ".join(f"{q:.3f}" for q in part["target_distance_min_quartiles"])
                  + f") at {part['target_distance_min_at']:.2f} of the episode, at the end "
                  f"{part['target_distance_final']:.3f} m; nearest distractor "
                  f"{part['distractor_distance_min']:.3f} m, at the end "
                  f"{part['distractor_distance_final']:.3f} m; nearest cube the "
                  f"target {part['closest_cube_is_target_final']:.2f}, joint motion "
                  f"{part['joint_motion_last_20']:.4f} rad/step, action change "
                  f"{part['action_change_last_20']:.4f}, saturated {part['action_saturated']:.2f}")
    result = {"run_dir": os.path.abspath(args.run_dir), "task": config.task,
              "algo": config.algo, "obs_mode": config.obs_mode,
              "source": f"checkpoint {step}" if args.checkpoint else
              f"policy saved after evaluation {step}",
              "episodes": args.episodes, "seed": args.seed,
              "device": jax.devices()[0].device_kind, "jax": jax.__version__,
              "date": datetime.date.today().isoformat(),
              "command": "python -m experiments.reaching_failures " + " ".join(
                  sys.argv[1:] if argv is None else argv),
              "members": rows}
    if args.out:
        with open(args.out, "w") as f:
            json.dump(finite_or_none(result), f, indent=2, allow_nan=False)
        print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
