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
