"""experiments.slate_embed_cost: the one-hot lookup's extra arithmetic, counted by XLA and
from the jaxpr."""

import json

from slate_support import TASK, TINY

from experiments import slate_embed_cost
from roca_jax import slate


def test_the_one_hot_lookup_costs_its_matmul_and_the_module_is_restored(tmp_path):
    sets = []
    for field, value in TINY.items():
        sets += ["--set", f"{field}={value}"]
    out = tmp_path / "cost.json"
    slate_embed_cost.main(["--task", TASK, "--preset", "quick", "--calls", "1", *sets,
                           "--out", str(out)])
    result = json.loads(out.read_text())
    onehot, gather = result["lookups"]["onehot"], result["lookups"]["gather"]
    # The one-hot product [B, T - 1, V] @ [V, d] and its table gradient, 2 FLOP per
    # multiply-add each: 2 * 2 * B * (T - 1) * V * d, with T = (16 / 4)^2 tokens, less the
    # gather's own backward (a scatter-add of B * (T - 1) * d values, counted as adds).
    b, t = TINY["batch_size"], (TINY["resolution"] // 4) ** 2
    v, d = TINY["vocab_size"], TINY["d_model"]
    extra = 4 * b * (t - 1) * v * d / 1e9
    assert 0.9 * extra <= onehot["gflop"] - gather["gflop"] <= extra
    # Counted from the jaxpr, the products differ by exactly the one-hot product and its
    # table gradient: the gather has none, and the rest of the step is the same.
    assert abs(onehot["products_gflop"] - gather["products_gflop"] - extra) < 1e-12
    assert result["vocab_size"] == TINY["vocab_size"]
    assert slate.OneHotEmbed.__name__ == "OneHotEmbed"
