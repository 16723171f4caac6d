"""What the benchmark scripts share: results are written as JSON naming the host CPU."""

import json

import pytest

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


HLO = """HloModule jit_f, entry_computation_layout={(f32[8,8]{1,0})->f32[]}

FileLocations
1 {file_name_id=1 function_name_id=1 line=6 end_line=6 column=6 end_column=39}

%fused_mul (p0: f32[8,8]) -> f32[8,8] {
  %p0 = f32[8,8]{1,0} parameter(0)
  ROOT %m = f32[8,8]{1,0} multiply(%p0, %p0)
}

%add_reducer (a: f32[], b: f32[]) -> f32[] {
  %a = f32[] parameter(0)
  %b = f32[] parameter(1)
  ROOT %s = f32[] add(%a, %b)
}

%body (t: (s32[], f32[8,8])) -> (s32[], f32[8,8]) {
  %t = (s32[], f32[8,8]{1,0}) parameter(0)
  %g = f32[8,8]{1,0} get-tuple-element(%t), index=1
  %f = f32[8,8]{1,0} fusion(%g), kind=kLoop, calls=%fused_mul
  %d = f32[8,8]{1,0} custom-call(%f, %g), custom_call_target="__cublas$gemm"
  %i = s32[] get-tuple-element(%t), index=0
  ROOT %r = (s32[], f32[8,8]{1,0}) tuple(%i, %d)
}

%cond (t2: (s32[], f32[8,8])) -> pred[] {
  %t2 = (s32[], f32[8,8]{1,0}) parameter(0)
  %j = s32[] get-tuple-element(%t2), index=0
  %c = s32[] constant(3)
  ROOT %lt = pred[] compare(%j, %c), direction=LT
}

%left (x: f32[8,8]) -> f32[8,8] {
  %x = f32[8,8]{1,0} parameter(0)
  ROOT %y = f32[8,8]{1,0} copy(%x)
}

%right (x2: f32[8,8]) -> f32[8,8] {
  %x2 = f32[8,8]{1,0} parameter(0)
  ROOT %y2 = f32[8,8]{1,0} negate(%x2)
}

ENTRY %main (x0: f32[8,8]) -> f32[] {
  %x0 = f32[8,8]{1,0} parameter(0)
  %z = s32[] constant(0)
  %init = (s32[], f32[8,8]{1,0}) tuple(%z, %x0)
  %w = (s32[], f32[8,8]{1,0}) while(%init), condition=%cond, body=%body
  %o = f32[8,8]{1,0} get-tuple-element(%w), index=1
  %p = pred[] constant(true)
  %k = f32[8,8]{1,0} conditional(%p, %o, %o), true_computation=%left, false_computation=%right
  %zero = f32[] constant(0)
  ROOT %sum = f32[] reduce(%k, %zero), dimensions={0,1}, to_apply=%add_reducer
}
"""


def test_kernel_ops_counts_what_control_flow_reaches_and_not_what_kernels_call():
    from experiments.common import kernel_ops

    # The loop body's fusion and gemm, its condition's compare, both branches' ops and the
    # entry's reduce; not the fused multiply, the reducer's add or any structural op.
    assert kernel_ops(HLO) == {"fusion": 1, "custom-call": 1, "compare": 1, "copy": 1,
                               "negate": 1, "reduce": 1, "total": 6}
    branches = HLO.replace("true_computation=%left, false_computation=%right",
                           "branch_computations={%left, %right}")
    assert kernel_ops(branches) == kernel_ops(HLO)
    with pytest.raises(ValueError, match="no ENTRY computation"):
        kernel_ops(HLO.replace("ENTRY ", ""))


def test_kernel_ops_counts_a_compiled_loop_body_once_on_this_backend():
    import jax
    import jax.numpy as jnp

    from experiments.common import kernel_ops

    def compiled_kernel_ops(fn, x):
        return kernel_ops(jax.jit(fn).lower(x).compile().as_text())

    def looped(x, trips):
        def body(c):
            return c[0] + 1, jnp.sin(c[1]) @ c[1]
        return jax.lax.while_loop(lambda c: c[0] < trips, body, (0, x))[1].sum()

    x = jnp.ones((8, 8))
    three = compiled_kernel_ops(lambda v: looped(v, 3), x)
    thirty = compiled_kernel_ops(lambda v: looped(v, 30), x)
    assert three == thirty and three["total"] >= 3  # the body's ops, not the trips
    assert three.get("fusion", 0) >= 1  # the sine runs inside a fusion, counted as one
