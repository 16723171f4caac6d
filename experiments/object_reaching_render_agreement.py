"""Object Reaching renderer against MuJoCo's ray caster, over many random states.

    python -m experiments.object_reaching_render_agreement [--states 200] [--image-size 64]
        [--out experiments/results/object_reaching_render_agreement.json]

For each state (cubes from the reset distribution, finger_120's joints uniform in the action
bounds), the pure-JAX renderer's per-pixel object id (0 table, 1 robot, 2..5 cubes, at pixel
centres) is compared with ``mujoco.mj_ray`` cast along the same rays on the same model
(``envs/assets/trifinger.xml``) and state. Also compares the hit distance where both agree.
"""

from __future__ import annotations

import argparse
import datetime
import sys

import jax
import mujoco
import numpy as np

import envs
from envs.object_reaching import (
    ACTION_HIGH,
    ACTION_LOW,
    load_model,
    mj_ray_image,
)
from experiments.common import write_result


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=200)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out",
                        default="experiments/results/object_reaching_render_agreement.json")
    args = parser.parse_args(argv)

    env, params = envs.make("ObjectReaching", image_size=args.image_size, supersample=1)
    k_reset, k_qpos = jax.random.split(jax.random.key(args.seed))
    states = jax.jit(jax.vmap(env.reset_state, in_axes=(0, None)))(
        jax.random.split(k_reset, args.states), params)
    states = states.replace(qpos=jax.random.uniform(
        k_qpos, (args.states, 3), minval=ACTION_LOW, maxval=ACTION_HIGH))
    ids = np.asarray(jax.jit(jax.vmap(env.object_id_mask, in_axes=(0, None)))(states, params))
    depth = np.asarray(jax.jit(jax.vmap(env.depth_image, in_axes=(0, None)))(states, params))
    model = load_model()
    data = mujoco.MjData(model)
    per_state, depth_err, confusion = [], [], np.zeros((6, 6), np.int64)
    for b in range(args.states):
        state = jax.tree.map(lambda x, b=b: x[b], states)
        ref_ids, ref_dist = mj_ray_image(env, state, model, data)
        same = ids[b] == ref_ids
        per_state.append(float(same.mean()))
        depth_err.append(float(np.abs(depth[b][same] - ref_dist[same]).max()))
        np.add.at(confusion, (ref_ids.ravel(), ids[b].ravel()), 1)
    per_state = np.array(per_state)
    result = {
        "benchmark": "object_reaching_render_agreement",
        "states": args.states,
        "image_size": args.image_size,
        "pixels": int(args.states * args.image_size**2),
        "agreement": float(per_state.mean()),
        "min_state_agreement": float(per_state.min()),
        "states_below_99_5_percent": int((per_state < 0.995).sum()),
        "max_depth_error_where_ids_agree_m": float(max(depth_err)),
        "confusion_mj_ray_rows_ours_columns": confusion.tolist(),
        "id_legend": {"0": "table", "1": "robot", "2-5": "cubes 0-3"},
        "date": datetime.date.today().isoformat(),
        "command": " ".join(["python -m experiments.object_reaching_render_agreement",
                             *(sys.argv[1:] if argv is None else argv)]),
    }
    print(f"agreement {result['agreement']:.6f} over {result['pixels']} pixels "
          f"(min per state {result['min_state_agreement']:.6f}); max depth error "
          f"{result['max_depth_error_where_ids_agree_m']:.2e} m")
    return write_result(result, args.out)


if __name__ == "__main__":
    main()
