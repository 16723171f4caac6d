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
