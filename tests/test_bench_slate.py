"""experiments.bench_slate --products-only: one SLATE step's matrix products per module."""

import json

import numpy as np
from slate_support import TASK, TINY

from experiments import bench_slate
from experiments.common import matmul_flops
from roca_jax.pretrain import Pretrainer
from roca_jax.slate import make_slate_config


def test_products_by_module_sum_to_the_step_and_count_a_dense_layer_by_hand(tmp_path):
    sets = []
    for field, value in TINY.items():
        sets += ["--set", f"{field}={value}"]
    out = tmp_path / "products.json"
    bench_slate.main(["--task", TASK, "--preset", "quick", "--products-only",
                      "--batch-sizes", "8", *sets, "--out", str(out)])
    row = json.loads(out.read_text())["rows"][0]
    modules = row["by_module_gflop"]
    # The decoder's first feed-forward layer: [B, T, d] @ [d, 4 d] with T = (16 / 4)^2 tokens,
    # 2 FLOP per multiply-add; its gradient is twice that (inputs and weights).
    b, t, d = 8, (TINY["resolution"] // 4) ** 2, TINY["d_model"]
    forward = 2 * b * t * d * 4 * d / 1e9
    assert modules["decoder/block_0/ffn_in"] == forward
    assert modules["decoder/block_0/ffn_in (backward)"] == 2 * forward
    # Costliest first, and together the whole step as matmul_flops counts it.
    assert list(modules.values()) == sorted(modules.values(), reverse=True)
    trainer = Pretrainer(make_slate_config(TASK, "quick", **TINY))
    frames = np.zeros((8, TINY["resolution"], TINY["resolution"], 3), np.uint8)
    total = matmul_flops(trainer.step, trainer.init(), frames) / 1e9
    assert abs(sum(modules.values()) - total) < 1e-12
    assert abs(row["products_gflop_per_step"] - total) < 1e-12
