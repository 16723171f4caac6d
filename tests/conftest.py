"""Shared test helpers. Compiled programs are cached on disk (JAX's persistent compilation
cache, ``.cache/jax-tests`` in the checkout unless ``JAX_COMPILATION_CACHE_DIR`` names another
folder): most of the suite's time is XLA compiling the same tiny training programs in several
tests, and a cached program is read back instead of compiled again. Subprocesses inherit the
setting through the environment. Delete the folder to time a cold run.

XLA:CPU also compiles at backend optimisation level 0, skips LLVM's expensive passes and
emits fusions the older way rather than through its MLIR fusion emitters (``_FAST_COMPILE``,
appended to ``XLA_FLAGS``): a clean checkout compiles everything once, and that is most of
CI's time (the suite took 9 min instead of 14 on the 2-core machine with the first two flags;
the third halves the compile time of the ALGOs' updates again, 26 s -> 14 s for four of them,
with the same losses). At level 0 one program, the continuous-action train step of
``tests/test_pixels.py``, computes NaN where levels 1 and 2 agree on finite numbers; that test
compiles it at the default level."""

import os

_FAST_COMPILE = ("--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
                 " --xla_cpu_use_fusion_emitters=false")
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_FAST_COMPILE}".strip()

import jax  # noqa: E402  (after XLA_FLAGS)

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(_ROOT, ".cache", "jax-tests"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))

import jax.numpy as jnp  # noqa: E402  (after the cache settings)
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from envs.shapes2d import COLORS, Shapes2DState  # noqa: E402

#: The test files that take longest on a cold compilation cache, longest first (about 90-220
#: CPU seconds each on the 2-core machine, 2026-12-17). ``make test`` hands whole files to its
#: two workers in collection order (``--dist loadfile --no-loadscope-reorder``; xdist's own
#: order is by number of tests, which put these last and left one worker running them
#: alone), so they go first and the many short files fill in at the end.
SLOW_FIRST = ("test_algos.py", "test_slate_sweep.py", "test_slate_pretrain.py",
              "test_trainer.py", "test_slate_modules.py", "test_object_reaching.py",
              "test_train_cli.py", "test_pixels.py", "test_slate_online.py",
              "test_sharding.py", "test_variants.py")


def pytest_collection_modifyitems(config, items):
    """The slow files first (``SLOW_FIRST``), each file's tests in their own order."""
    rank = {name: i for i, name in enumerate(SLOW_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


def hand_state(env, positions, active=None, step=0):
    """A Shapes2D state with the given (row, col) per object and default shapes/colours."""
    n = env.num_objects
    positions = np.asarray(positions, np.int32)
    assert positions.shape == (n, 2)
    active = np.ones(n, bool) if active is None else np.asarray(active, bool)
    return Shapes2DState(
        positions=jnp.asarray(positions),
        active=jnp.asarray(active),
        shapes=jnp.asarray(np.arange(n) % 8, jnp.int32),
        colors=jnp.asarray(COLORS[np.arange(n) % 8]),
        step=jnp.int32(step),
        episode_return=jnp.float32(0.0),
    )


@pytest.fixture
def make_state():
    return hand_state
