"""experiments.reaching_failures: per-step traces of greedy Object Reaching episodes and their
per-outcome summary."""

import jax
import numpy as np
import pytest

import envs
from experiments.reaching_failures import main, summarise, trace
from roca_jax.config import make_config
from roca_jax.trainer import make_train

TINY = dict(num_envs=2, total_steps=8, prefill_steps=4, buffer_size=16, batch_size=4,
            eval_every=4, eval_episodes=2, unseen_eval_episodes=0, hidden=8, num_layers=1,
            embed_dim=8, head_hidden=8, updates_per_step=1)


def records_of_three_episodes():
    """Three episodes of 5 steps, the target cube 1, 2 and 0: the first touches its target
    at step 2, the second a distractor at step 1, the third times out 0.03 m from its
    target with cube 3 nearer at the end."""
    steps, n = 5, 3
    distance = np.full((steps, n, 4), 0.2, np.float32)
    distance[:3, 0, 1] = [0.10, 0.05, 0.01]
    distance[:2, 1, 0] = [0.08, 0.015]  # cube 0 is episode 1's distractor
    distance[:, 2, 0] = [0.09, 0.05, 0.03, 0.04, 0.035]
    distance[:, 2, 3] = [0.2, 0.1, 0.05, 0.03, 0.02]
    alive = np.ones((steps, n), bool)
    alive[3:, 0] = False
    alive[2:, 1] = False
    success = np.zeros((steps, n), bool)
    success[2, 0] = True
    distractor = np.zeros((steps, n), bool)
    distractor[1, 1] = True
    qpos = np.zeros((steps, n, 3), np.float32)
    qpos[:, 2, 0] = [0.0, 0.1, 0.2, 0.2, 0.2]
    action = np.zeros((steps, n, 3), np.float32)
    action[:, 0, :] = 1.0  # saturated throughout
    return {"alive": alive, "distance": distance, "success": success,
            "distractor": distractor, "qpos": qpos, "action": action,
            "target": np.array([1, 2, 0])}


def test_summary_splits_the_episodes_by_outcome():
    out = summarise(records_of_three_episodes(), 0.021)
    assert out["share"] == pytest.approx({"target": 1 / 3, "distractor": 1 / 3,
                                          "timeout": 1 / 3})
    hit, miss = out["by_outcome"]["target"], out["by_outcome"]["timeout"]
    assert hit["target_distance_min"] == pytest.approx(0.01)
    assert hit["target_distance_final"] == pytest.approx(0.01)
    assert hit["length"] == 3 and hit["action_saturated"] == 1.0
    assert hit["closest_cube_is_target_final"] == 1.0
    assert miss["target_distance_min"] == pytest.approx(0.03)
    assert miss["target_distance_final"] == pytest.approx(0.035)
    assert miss["closest_cube_is_target_final"] == 0.0  # cube 3 at 0.02 is nearer
    assert miss["distractor_distance_min"] == pytest.approx(0.02)
    assert miss["distractor_distance_final"] == pytest.approx(0.02)
    assert miss["target_distance_min_at"] == pytest.approx(2 / 5)  # step 2 of 5
    assert hit["target_distance_min_at"] == pytest.approx(2 / 3)
    assert hit["distractor_distance_min"] == pytest.approx(0.2)
    assert miss["length"] == 5 and miss["action_saturated"] == 0.0
    # joint 0 moved 0.1, 0.1, 0, 0 over the last steps: a mean of 0.2 / (4 x 3)
    assert miss["joint_motion_last_20"] == pytest.approx(0.2 / 12)
    # episode 1 (target cube 2 at 0.2 throughout) touched a distractor
    assert out["by_outcome"]["distractor"]["target_distance_min"] == pytest.approx(0.2)


@pytest.fixture(scope="module")
def tiny_trainer():
    env, params = envs.make("ObjectReaching")
    return make_train(make_config("object_reaching", "quick", obs_mode="state", **TINY),
                      env=(env, params.replace(max_steps=4)))


def test_trace_records_what_the_environment_computes(tiny_trainer):
    trainer = tiny_trainer
    key = jax.random.key(3)
    runner = trainer.init(key, trainer.config)
    actor = trainer.policy_params(runner.train)
    records = jax.tree.map(np.asarray, trace(trainer, actor, jax.random.key(5), 3))
    assert records["distance"].shape == (4, 3, 4)
    assert records["action"].shape == (4, 3, 3) and records["qpos"].shape == (4, 3, 3)
    assert records["alive"][0].all()
    # the first step again by hand, from the same reset keys
    env, params = trainer.env, trainer.env_params
    k_reset = jax.random.split(jax.random.key(5), 3)[0]
    state = jax.vmap(env.reset_state, in_axes=(0, None))(jax.random.split(k_reset, 3), params)
    np.testing.assert_array_equal(records["target"], np.asarray(state.target))
    new, *_ = jax.vmap(env.step_state, in_axes=(0, 0, 0, None))(
        jax.random.split(jax.random.key(0), 3), state, records["action"][0], params)
    np.testing.assert_allclose(records["distance"][0],
                               np.asarray(jax.vmap(env.touch_distances)(new)), rtol=1e-6)
    np.testing.assert_allclose(records["qpos"][0], np.asarray(new.qpos), rtol=1e-6)
    # the greedy action is the actor's tanh(mean) of the reset state's object vectors
    z = jax.vmap(env.object_features, in_axes=(0, None))(state, params)
    np.testing.assert_allclose(records["action"][0],
                               np.asarray(trainer.act(actor, z, None, greedy=True)), rtol=1e-6)


def test_a_run_of_another_task_is_refused(tmp_path, capsys):
    (tmp_path / "config.json").write_text(
        '{"config": ' + make_config("navigation3x3", "quick").to_json() + '}')
    with pytest.raises(SystemExit):
        main(["--run-dir", str(tmp_path)])
    assert "Navigation3x3" in capsys.readouterr().err
