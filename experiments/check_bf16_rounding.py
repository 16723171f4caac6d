"""Does this backend round a bfloat16 matmul's output that the program casts to float32?

Until commit b39355a every model's last layer was ``nn.Dense(dtype=bfloat16)`` followed by
``.astype(float32)`` in bf16 runs. Rounded to bf16, a value near 0.9 moves in steps of 2^-8
(0.0039), about the spread of Object Reaching's Q over actions. XLA may skip that rounding
(``xla_allow_excess_precision``, on by default); the development CPU skips it in some
programs and not in others (``experiments/results/check_bf16_rounding_cpu.json``). This measures,
on the default backend and with the default flags, the share of such outputs that equal
their own bf16 rounding (1.0: rounded; near 0: kept in float32), for that old layer and for
the current ``MLP`` (whose last layer asks for float32), at the paper's head width, in a
jitted function as the trainer runs it, and inside a gradient step. The biases are zero at
initialisation, so the share measures the product's rounding: XLA may add a trained bias in
float32 after a rounded product, which shifts the grid by a constant without refining it
(the differences between two actions' values keep the product's steps).

    python -m experiments.check_bf16_rounding --out check_bf16_rounding_<card>.json
"""

import argparse
import datetime
import json
import platform
import sys

import flax.linen as nn
import jax
import jax.numpy as jnp

from experiments.common import write_result
from roca_jax.networks import MLP


class _OldMLP(nn.Module):
    """``roca_jax.networks.MLP`` as it was before b39355a, for one hidden layer: Dense (bf16)
    -> LayerNorm -> ReLU -> Dense (bf16), then cast to float32."""

    width: int
    out_dim: int

    @nn.compact
    def __call__(self, x):
        x = nn.Dense(self.width, dtype=jnp.bfloat16, name="hidden_0")(x)
        x = nn.relu(nn.LayerNorm(dtype=jnp.float32, name="norm_0")(x))
        return nn.Dense(self.out_dim, dtype=jnp.bfloat16, name="out")(x).astype(jnp.float32)


def share_on_grid(values: jax.Array) -> float:
    values = jnp.asarray(values, jnp.float32)
    return float(jnp.mean(values == values.astype(jnp.bfloat16).astype(jnp.float32)))


def measure(width: int = 512, batch: int = 4096, seed: int = 0) -> dict:
    x = jax.random.normal(jax.random.key(seed), (batch, width), jnp.float32)
    results = {}
    cases = []
    for out_dim in (1, 6):  # a value or reward head; an actor's mean and log-std for 3 dims
        cases += [(f"old_mlp_out{out_dim}", _OldMLP(width, out_dim)),
                  (f"current_mlp_out{out_dim}", MLP([width], out_dim, dtype=jnp.bfloat16))]
    for name, model in cases:
        params = model.init(jax.random.key(seed + 1), x)
        out = jax.jit(model.apply)(params, x)
        strict = jax.jit(model.apply, compiler_options={"xla_allow_excess_precision": False})(
            params, x)

        # Inside a gradient step, as the critic's output is used: the loss's value and the
        # outputs it returns as an auxiliary.
        def loss(p, model=model):
            y = model.apply(p, x)
            return jnp.mean(jnp.square(y - 0.9)), y

        (_, in_grad), _ = jax.jit(jax.value_and_grad(loss, has_aux=True))(params)
        results[name] = {
            "share_on_bf16_grid_default_flags": share_on_grid(out),
            "share_on_bf16_grid_in_a_gradient_step": share_on_grid(in_grad),
            "share_on_bf16_grid_without_excess_precision": share_on_grid(strict),
        }
    return results


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--width", type=int, default=512)
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    device = jax.devices()[0]
    report = {
        "benchmark": "check_bf16_rounding",
        "command": " ".join(["python -m experiments.check_bf16_rounding",
                             *(sys.argv[1:] if argv is None else argv)]),
        "date": datetime.date.today().isoformat(),
        "device": getattr(device, "device_kind", str(device)),
        "platform": device.platform,
        "jax": jax.__version__,
        "python": platform.python_version(),
        "width": args.width,
        "batch": args.batch,
        "results": measure(args.width, args.batch),
        "reading": "share of outputs equal to their own bf16 rounding: 1.0 means rounded to "
                   "bf16, near 0 means kept in float32",
    }
    print(json.dumps(report["results"], indent=2))
    return write_result(report, args.out)


if __name__ == "__main__":
    main()
