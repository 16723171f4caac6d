"""Random Flax parameters drawn with numpy, for tests: Flax's own initialisers are many small
random ops that each compile on the CPU, which dominates a tiny test's run time."""

import jax
import jax.numpy as jnp
import numpy as np


def draw_params(shapes, seed: int = 0, noise: float = 0.1):
    """Fill a pytree of ``ShapeDtypeStruct`` (from ``jax.eval_shape`` of an ``init``):
    kernels ~ N(0, 1/fan_in), LayerNorm scales ~ 1 + noise * N(0, 1), other leaves
    ~ noise * N(0, 1)."""
    rng = np.random.default_rng(seed)

    def draw(path, leaf):
        name = path[-1].key
        if name == "kernel":
            return jnp.asarray(rng.normal(size=leaf.shape) / np.sqrt(leaf.shape[-2]), leaf.dtype)
        return jnp.asarray((name == "scale") + noise * rng.normal(size=leaf.shape), leaf.dtype)

    return jax.tree_util.tree_map_with_path(draw, shapes)


def constant_output(variables, path, bias):
    """Copy of ``variables`` whose Dense at ``path`` outputs ``bias`` whatever its input (its
    kernel zeroed), for closed-form checks of a network's downstream maths."""
    if not path:
        return {
            "kernel": np.zeros(variables["kernel"].shape, np.float32),
            "bias": np.broadcast_to(np.asarray(bias, np.float32), variables["bias"].shape),
        }
    return {**variables, path[0]: constant_output(variables[path[0]], path[1:], bias)}
