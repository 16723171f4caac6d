"""Learning on the CPU (slow; ``make test-learning``, not run by CI).

Navigation3x3: one movable object and the goal on a 3x3 grid. From a start at Manhattan
distance d the best return is 0.99 - 0.01 (d - 1) = 1 - 0.01 d (nothing can block the way),
so the optimal expected return over uniform starts is exactly computable.
"""

import dataclasses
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


#: XLA:CPU's defaults, as a user's run is compiled (tests/conftest.py trades them for compile
#: time in the fast tests, whose programs run for moments; these run for minutes).
FULL_OPTIMISATION = {"xla_backend_optimization_level": 2,
                     "xla_llvm_disable_expensive_passes": False,
                     "xla_cpu_use_fusion_emitters": True}


def train_both_backups(base) -> dict:
    """``base`` with SAC's soft backup and with rewards only, seed 0 each, as one vmapped
    program (a sweep over the vmappable field): the metrics, members first (soft, rewards
    only)."""
    trainer = make_train(base)
    configs = [dataclasses.replace(trainer.config, entropy_backup=b) for b in (1.0, 0.0)]
    keys = jax.vmap(jax.random.key)(np.zeros(2, np.int32))
    train = jax.jit(jax.vmap(trainer.train), compiler_options=FULL_OPTIMISATION)
    return train(keys, stack_configs(configs))[1]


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
    train = jax.jit(jax.vmap(trainer.train), compiler_options=FULL_OPTIMISATION)
    _, metrics = train(keys, stack_configs([trainer.config] * seeds))
    curve = np.asarray(metrics["eval_return"]).mean(axis=0)  # mean over seeds, per evaluation
    print("greedy evaluation return per evaluation:", np.round(curve, 3).tolist())
    assert curve[-1] >= optimal - 0.1
    # No late collapse: the last half of training stays within 0.1 of optimal throughout.
    assert (curve[len(curve) // 2:] >= optimal - 0.1).all(), curve


@pytest.mark.slow
def test_rewards_only_backup_keeps_navigation3x3_solved_where_the_soft_backup_unlearns_it():
    """The paper's entropy target (0.6 log|A|) and the discrete SAC code's alpha 0.1: the
    entropy bonus alpha H (about 0.08 per step) outweighs the -0.01 step reward, so with
    SAC's soft backup ending an episode forfeits more bonus than the goal's +1 pays, and the
    greedy policy learns to wander out the 100 steps (return -1). Backing up rewards only
    (``entropy_backup=0``) removes that incentive. Both arms are one vmapped program (a sweep
    over the vmappable field), seed 0 each, 8,504 steps (measured: 3 seeds of each arm for
    20k steps in experiments/results/navigation3x3_entropy_backup_quick_cpu)."""
    optimal = optimal_navigation3x3_return()
    base = make_config("Navigation3x3", "quick", total_steps=8_000, eval_every=2_000,
                       target_entropy_coef=0.6, init_alpha=0.1)
    assert base.run_steps == 8_504
    metrics = train_both_backups(base)
    soft, rewards_only = np.asarray(metrics["eval_return"])
    print("soft backup:", np.round(soft, 3).tolist(), "rewards only:",
          np.round(rewards_only, 3).tolist())
    assert (rewards_only[1:] >= optimal - 0.1).all(), rewards_only
    assert soft[-1] <= -0.5, soft  # wanders: at most one episode in two reaches the goal
    # The soft critic values the start above anything reachable (the optimum is 0.98): it
    # counts the entropy bonus of living on; the rewards-only critic does not.
    q_soft, q_rewards = np.asarray(metrics["eval_q_start"])[:, -1]
    assert q_soft > optimal + 0.2 and q_rewards < optimal + 0.05, (q_soft, q_rewards)


@pytest.mark.slow
def test_object_reaching_from_object_vectors_learns_with_the_rewards_only_backup():
    """Object Reaching, quick preset, ROCA:state, seed 0, both backups in one vmapped
    program, 100,504 environment steps each (about 10 minutes on a 2-core CPU). With SAC's
    soft backup and alpha starting at 1, living on is worth far more than the target's
    reward of 1 and touching any cube ends the episode, so the policy learns to touch
    nothing; backing up rewards only (the presets' choice, ``config.CONTINUOUS``) it learns
    to touch the violet cube (measured over 3 seeds at gamma 0.99:
    experiments/results/object_reaching_state_entropy_backup_quick_cpu). At the presets'
    gamma 0.95 (session 49) the rewards-only arm ends at 0.93 and the soft one at 0.00."""
    base = make_config("ObjectReaching", "quick", total_steps=100_000, eval_every=25_000)
    assert base.run_steps == 100_504 and base.entropy_backup == 0.0
    metrics = train_both_backups(base)
    soft, rewards_only = np.asarray(metrics["eval_success"])
    print("greedy success, soft backup:", np.round(soft, 3).tolist(), "rewards only:",
          np.round(rewards_only, 3).tolist())
    # The uniform random policy touches the target in 0.36 of the episodes.
    assert rewards_only[-1] >= 0.8, rewards_only
    assert (soft[1:] <= 0.1).all(), soft
    # The soft critic values the start far above the one reward an episode can pay.
    q_soft, q_rewards = np.asarray(metrics["eval_q_start"])[:, -1]
    assert q_soft > 2.0 and q_rewards < 1.1, (q_soft, q_rewards)
