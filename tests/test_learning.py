"""Learning on the CPU (slow; ``make test-learning``, not run by CI).

Navigation3x3: one movable object and the goal on a 3x3 grid. From a start at Manhattan
distance d the best return is 0.99 - 0.01 (d - 1) = 1 - 0.01 d (nothing can block the way),
so the optimal expected return over uniform starts is exactly computable.
"""

import itertools

import jax
import numpy as np
import pytest

from roca_jax.config import make_config, stack_configs
from roca_jax.trainer import make_train


def optimal_navigation3x3_return() -> float:
    cells = list(itertools.product(range(3), range(3)))
    returns = [1 - 0.01 * (abs(a[0] - b[0]) + abs(a[1] - b[1]))
               for a, b in itertools.permutations(cells, 2)]
    return float(np.mean(returns))


@pytest.mark.slow
def test_quick_preset_solves_navigation3x3_and_stays_solved():
    optimal = optimal_navigation3x3_return()
    assert optimal == pytest.approx(0.98, abs=1e-9)
    # 18,504 environment steps (prefill 504 + 9 x 2,000), within 5 minutes on a 2-core CPU.
    config = make_config("Navigation3x3", "quick", total_steps=18_000, eval_every=2_000)
    assert config.run_steps == 18_504
    trainer = make_train(config)
    seeds = 2
    keys = jax.vmap(jax.random.key)(np.arange(seeds))
    # Compiled as a user's run is, with XLA:CPU's defaults (tests/conftest.py trades them for
    # compile time in the fast tests, whose programs run for moments; this one runs for
    # minutes).
    full = {"xla_backend_optimization_level": 2, "xla_llvm_disable_expensive_passes": False,
            "xla_cpu_use_fusion_emitters": True}
    train = jax.jit(jax.vmap(trainer.train), compiler_options=full)
    _, metrics = train(keys, stack_configs([trainer.config] * seeds))
    curve = np.asarray(metrics["eval_return"]).mean(axis=0)  # mean over seeds, per evaluation
    print("greedy evaluation return per evaluation:", np.round(curve, 3).tolist())
    assert curve[-1] >= optimal - 0.1
    # No late collapse: the last half of training stays within 0.1 of optimal throughout.
    assert (curve[len(curve) // 2:] >= optimal - 0.1).all(), curve
