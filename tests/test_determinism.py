"""``request_gpu_determinism``: the XLA flag is set before JAX starts, the user's own setting
is kept, and a process that has already computed is told that the flag came too late.

Each case runs in a fresh interpreter, since XLA reads ``XLA_FLAGS`` once per process."""

import os
import subprocess
import sys

import pytest

SCRIPT = r"""
import os, sys
from roca_jax.cli import request_gpu_determinism
if sys.argv[1] == "late":
    import jax.numpy as jnp
    float(jnp.ones(2).sum())  # the CPU backend starts here
got = request_gpu_determinism(sys.argv[1] != "off")
import jax.numpy as jnp
assert float(jnp.arange(4.0).sum()) == 6.0  # the flag is one XLA knows, on the CPU too
print(got, os.environ.get("XLA_FLAGS", ""))
"""


def run(case, flags=None):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if flags is not None:
        env["XLA_FLAGS"] = flags
    done = subprocess.run([sys.executable, "-c", SCRIPT, case], env=dict(env, JAX_PLATFORMS="cpu"),
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    got, _, flags = done.stdout.strip().partition(" ")
    return got, flags


@pytest.mark.parametrize("case, flags, expected", [
    ("on", None, ("True", "--xla_gpu_deterministic_ops=true")),
    ("on", "--xla_cpu_enable_fast_math=false",
     ("True", "--xla_cpu_enable_fast_math=false --xla_gpu_deterministic_ops=true")),
    ("off", None, ("False", "")),
    ("on", "--xla_gpu_deterministic_ops=false", ("False", "--xla_gpu_deterministic_ops=false")),
    ("off", "--xla_gpu_deterministic_ops=true", ("True", "--xla_gpu_deterministic_ops=true")),
    ("late", None, ("False", "")),
])
def test_the_flag_is_requested_once_and_only_before_jax_starts(case, flags, expected):
    assert run(case, flags) == expected
