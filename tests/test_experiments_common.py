"""What the benchmark scripts share: results are written as JSON naming the host CPU."""

import json

import roca_jax.cli
from experiments.common import write_result


def test_write_result_adds_the_host_cpu_and_keeps_the_rest(tmp_path, monkeypatch):
    monkeypatch.setattr(roca_jax.cli, "host_cpu", lambda: "Test CPU 9000")
    path = tmp_path / "result.json"
    out = write_result({"device": "cpu", "ms": 1.5}, str(path))
    assert out == {"device": "cpu", "ms": 1.5, "host_cpu": "Test CPU 9000"}
    assert json.loads(path.read_text()) == out
    # A result that names its host already keeps it (e.g. one read back from a GPU machine).
    assert write_result({"host_cpu": "Other"}, None) == {"host_cpu": "Other"}


def test_write_result_writes_strict_json_with_null_for_numbers_it_could_not_have(tmp_path):
    path = tmp_path / "result.json"
    out = write_result({"gflop": {"update": float("nan"), "env": 2.5},
                        "rates": [1.0, float("inf")], "host_cpu": "x"}, str(path))
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"gflop": {"update": None, "env": 2.5}, "rates": [1.0, None],
                                "host_cpu": "x"}
    # The returned dict keeps the floats for the caller; only the file is made strict.
    assert out["gflop"]["env"] == 2.5 and out["gflop"]["update"] != out["gflop"]["update"]


def test_call_cost_counts_from_the_compiled_program_where_the_lowered_has_no_count(
        monkeypatch):
    import jax
    import jax.numpy as jnp

    from experiments.profile_loop import call_cost, cost_source

    def matmul(a, b):
        return a @ b

    a, b = jnp.ones((8, 16)), jnp.ones((16, 4))
    # 8 x 4 outputs, each 16 multiplies and 16 adds: 1,024 floating-point operations.
    assert call_cost(matmul, a, b)[0] * 1e9 == 1024
    assert cost_source() == "lowered"
    # As on the GPU backend: the lowered program carries no count.
    monkeypatch.setattr(jax.stages.Lowered, "cost_analysis", lambda self: None)
    flops, nbytes = call_cost(matmul, a, b)
    assert flops * 1e9 == 1024 and nbytes > 0
    assert cost_source() == "compiled"


def test_matmul_flops_counts_products_convolutions_scans_and_the_costlier_branch():
    import jax
    import jax.numpy as jnp
    import pytest

    from experiments.common import matmul_flops

    a, b = jnp.ones((4, 8)), jnp.ones((8, 16))
    # 4 x 16 outputs, each 8 multiply-adds.
    assert matmul_flops(lambda a, b: a @ b, a, b) == 1024
    # Inside a jit, and 5 times in a scan of length 5; elementwise work is not counted.
    inner = jax.jit(lambda a, b: jnp.tanh(a @ b) + 1.0)
    assert matmul_flops(inner, a, b) == 1024
    assert matmul_flops(lambda a, b: jax.lax.scan(
        lambda c, _: (c, a @ b), 0.0, None, length=5)[1], a, b) == 5 * 1024
    # A cond counts its costlier branch: the one with two products.
    assert matmul_flops(lambda p, a, b: jax.lax.cond(
        p, lambda: a @ b, lambda: (a @ b) @ jnp.ones((16, 16))), True, a, b) == 1024 + 2048
    # A batched product: 3 x (4 x 16 outputs x 8).
    assert matmul_flops(lambda a, b: jnp.einsum("bij,bjk->bik", a, b),
                        jnp.ones((3, 4, 8)), jnp.ones((3, 8, 16))) == 3 * 1024

    def conv(x, w, groups=1):
        return jax.lax.conv_general_dilated(x, w, (1, 1), "SAME", feature_group_count=groups)

    x = jnp.ones((2, 3, 10, 10))
    # 2 x 5 x 10 x 10 outputs, each over 3 input channels x a 3 x 3 window.
    per_conv = 2 * (2 * 5 * 10 * 10) * (3 * 9)
    assert matmul_flops(conv, x, jnp.ones((5, 3, 3, 3))) == per_conv
    # Its gradient in both arguments: the forward, the input's and the (batch-grouped)
    # kernel's gradient convolutions, each as costly as the forward.
    both = jax.grad(lambda x, w: conv(x, w).sum(), argnums=(0, 1))
    assert matmul_flops(both, x, jnp.ones((5, 3, 3, 3))) == 3 * per_conv
    # Grouped (3 groups of one input channel, 2 outputs each): 2 x 6 x 100 outputs x 9.
    assert matmul_flops(lambda x, w: conv(x, w, 3), x, jnp.ones((6, 1, 3, 3))) == 2 * 1200 * 9
    def loop(a):
        return jax.lax.while_loop(lambda c: c.sum() < 10, lambda c: c @ c, a)

    # A while_loop's trip count is not in the jaxpr: refused, or counted as told.
    with pytest.raises(ValueError, match="while_loop"):
        matmul_flops(loop, jnp.ones((2, 2)))
    assert matmul_flops(loop, jnp.ones((2, 2)), while_trips=3) == 3 * 16
