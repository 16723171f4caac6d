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


def test_profile_slate_times_pieces_and_counts_the_cnn_by_hand(tmp_path):
    """experiments.profile_slate: each piece timed, with its products. The CNN's, forward and
    backward, by hand: the first conv (3 input channels, images not differentiated) forward
    and weight gradient, the later convs forward, weight and input gradients, and the
    position embedding (4 ramps to C channels, once per call, not per image) twice."""
    from experiments import profile_slate

    sets = []
    for field, value in TINY.items():
        sets += ["--set", f"{field}={value}"]
    out = tmp_path / "profile.json"
    profile_slate.main(["--task", TASK, "--preset", "quick", *sets, "--pieces", "cnn",
                        "optimizer", "decoder", "--iters", "2", "--repeats", "1",
                        "--out", str(out)])
    result = json.loads(out.read_text())
    assert result["batch_size"] == 8 and result["iters"] == 2 and result["repeats"] == 1
    pieces = result["pieces"]
    assert list(pieces) == ["cnn", "optimizer", "decoder"]
    assert all(p["ms"] > 0 for p in pieces.values())
    b, r, c, k = 8, TINY["resolution"], TINY["cnn_channels"], 5
    first = 2 * b * r * r * c * 3 * k * k
    later = 2 * b * r * r * c * c * k * k
    ramps = 2 * r * r * 4 * c
    expected = 2 * first + 3 * later * (TINY["cnn_layers"] - 1) + 2 * ramps
    assert pieces["cnn"]["products_gflop"] * 1e9 == expected
    assert pieces["optimizer"]["products_gflop"] == 0
    # The decoder's products include its first feed-forward layer's, forward and backward.
    t, d = (r // 4) ** 2, TINY["d_model"]
    assert pieces["decoder"]["products_gflop"] * 1e9 > 3 * 2 * b * t * d * 4 * d
    assert "share_of_step" not in pieces["cnn"]  # no step to hold the pieces against
