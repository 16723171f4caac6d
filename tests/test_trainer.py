"""The compiled ROCA:state trainer at tiny sizes: it runs, seeds vmap, configs are checked."""

import dataclasses
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from roca_jax.config import TrainConfig, make_config, stack_configs
from roca_jax.losses import action_vector, double_q_values
from roca_jax.trainer import Q_CANDIDATES, Trainer, make_train, polyak, q_action_spread

TINY = dict(num_envs=4, total_steps=48, prefill_steps=16, buffer_size=64, batch_size=8,
            eval_every=16, eval_episodes=3, hidden=8, num_layers=1, embed_dim=8,
            head_hidden=8, updates_per_step=1)


@pytest.fixture(scope="module")
def trainer():
    return make_train(make_config("navigation3x3", "quick", **TINY))


@pytest.fixture(scope="module")
def train_two(trainer):
    """The compiled two-member training run, shared by the tests that vmap two members (the
    members' config values are arguments, so other values reuse the program)."""
    return jax.jit(jax.vmap(trainer.train))


@pytest.fixture(scope="module")
def two_seeds(trainer, train_two):
    keys = jax.random.split(jax.random.key(0), 2)
    configs = stack_configs([trainer.config, trainer.config])
    return train_two(keys, configs), keys


def test_trainer_resolves_the_task_and_derives_shapes(trainer):
    assert trainer.config.task == "Navigation3x3"
    assert (trainer.num_slots, trainer.slot_dim) == (2, 5)
    assert trainer.models.action_size == 4
    assert trainer.config.prefill_iters == 4 and trainer.config.num_evals == 2
    assert trainer.config.run_steps == 48  # the last env_steps logged below


def test_a_compiled_training_run_gives_finite_metrics(two_seeds, trainer):
    (runner, metrics), _ = two_seeds
    assert metrics["critic_loss"].shape == (2, trainer.config.num_evals)
    for name in ("critic_loss", "actor_loss", "transition_loss", "reward_loss", "alpha",
                 "eval_return"):
        assert np.isfinite(np.asarray(metrics[name])).all(), name
    # 4 prefill iterations then 2 chunks of 4 iterations, 4 environments each.
    assert np.asarray(metrics["env_steps"])[:, -1].tolist() == [48, 48]
    assert np.asarray(metrics["updates"])[:, -1].tolist() == [8, 8]
    assert np.asarray(runner.buffer.size).tolist() == [48, 48]


def test_vmapped_seeds_differ_and_equal_the_same_seed_run_alone(two_seeds, trainer):
    (_, metrics), keys = two_seeds
    assert not np.allclose(metrics["critic_loss"][0], metrics["critic_loss"][1])
    _, alone = jax.jit(trainer.train)(keys[1], trainer.config)
    np.testing.assert_allclose(metrics["critic_loss"][1], alone["critic_loss"], rtol=2e-5,
                               atol=1e-6)
    np.testing.assert_allclose(metrics["eval_return"][1], alone["eval_return"], atol=1e-6)


def test_per_seed_hyperparameters_enter_the_optimizers(trainer, train_two):
    cfgs = [trainer.config.replace(lr_value=1e-3), trainer.config.replace(lr_value=0.0)]
    keys = jnp.stack([jax.random.key(3), jax.random.key(3)])
    runner, _ = train_two(keys, stack_configs(cfgs))
    lr = runner.train.opt_values.hyperparams["learning_rate"]
    np.testing.assert_allclose(np.asarray(lr), [1e-3, 0.0])
    v0 = jax.tree.leaves(runner.train.values)[0]
    first = jax.jit(jax.vmap(lambda k, c: trainer.start(k, c)[0].train.values))
    start = jax.tree.leaves(first(keys, stack_configs(cfgs)))[0]
    assert not np.allclose(v0[0], start[0])  # lr 1e-3 moved the value models
    np.testing.assert_array_equal(v0[1], start[1])  # lr 0 left them where they started


def test_replay_holds_final_slots_of_finished_episodes(trainer):
    runner = jax.jit(trainer.init)(jax.random.key(1), trainer.config)
    data = runner.buffer.data
    size = int(runner.buffer.size)
    obs, nxt = np.asarray(data.obs[:size]), np.asarray(data.next_obs[:size])
    term = np.asarray(data.terminated[:size])
    # A terminal transition's next slots show the moved object out of play (flag 0), never
    # the first state of the next episode (where every object is in play).
    if term.any():
        assert (nxt[term == 1][:, 0, 2] == 0).all()
    live = term == 0
    assert (nxt[live][:, :, 2] == 1).all()
    # Within an episode, next slots differ from current ones by at most one cell of one object.
    moved = np.abs(nxt[live][:, :, :2] - obs[live][:, :, :2]).sum(axis=(1, 2))
    assert (moved <= 0.5 + 1e-6).all()


def test_truncations_bootstrap_unless_configured_as_terminal(trainer):
    """Episodes of 3 steps: with ``bootstrap_truncation=False`` the steps the time limit cut
    are stored as terminal; by default only the real terminations are, and the rest of the
    prefill (same key, same random actions) is the same either way."""
    env = envs.make("Navigation3x3", max_steps=3)
    data = {}
    for flag in (True, False):
        t = make_train(trainer.config.replace(bootstrap_truncation=flag), env=env)
        runner = jax.jit(t.init)(jax.random.key(1), t.config)
        data[flag] = jax.tree.map(np.asarray, runner.buffer.data)
    n, size = trainer.config.num_envs, trainer.config.prefill_iters * trainer.config.num_envs
    term = data[True].terminated[:size].reshape(-1, n)  # [prefill step, env]
    # Each environment's episode step: the time limit cuts the third unless it terminated.
    length = np.zeros(n, int)
    cut = np.zeros_like(term, bool)
    for i in range(len(term)):
        length += 1
        cut[i] = (length == 3) & (term[i] == 0)
        length[(term[i] == 1) | (length == 3)] = 0
    assert cut.sum() >= 2
    np.testing.assert_array_equal(data[False].terminated[:size].reshape(-1, n),
                                  (term == 1) | cut)
    for name in ("obs", "action", "reward", "next_obs"):
        np.testing.assert_array_equal(getattr(data[False], name), getattr(data[True], name))


def test_bfloat16_replay_halves_the_slots_and_samples_float32(trainer):
    half = make_train(trainer.config.replace(replay_dtype="bfloat16"))
    runner = jax.jit(half.init)(jax.random.key(1), half.config)
    full = jax.jit(trainer.init)(jax.random.key(1), trainer.config)
    data, ref = runner.buffer.data, full.buffer.data
    assert data.obs.dtype == data.next_obs.dtype == jnp.bfloat16
    assert data.obs.nbytes * 2 == ref.obs.nbytes
    assert data.reward.dtype == jnp.float32 and data.action.dtype == jnp.int32
    # The same prefill, rounded: cell positions and flags are exact in bfloat16.
    np.testing.assert_array_equal(np.asarray(data.obs, np.float32), np.asarray(ref.obs))
    batch = jax.jit(half.buffer.sample)(runner.buffer, jax.random.key(2))
    from roca_jax.trainer import _widen_observations

    wide = _widen_observations(batch)
    assert wide.obs.dtype == wide.next_obs.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(wide.obs), np.asarray(batch.obs, np.float32))


def test_polyak_moves_the_target_by_tau():
    target = {"w": jnp.array([0.0, 1.0])}
    online = {"w": jnp.array([1.0, 3.0])}
    np.testing.assert_allclose(polyak(target, online, 0.25)["w"], [0.25, 1.5])


@pytest.mark.parametrize(
    "overrides,message",
    [({"batch_size": 32, "prefill_steps": 16}, "batch_size=32 is larger than prefill_steps=16"),
     ({"buffer_size": 8}, "buffer_size=8 cannot hold prefill_steps=16"),
     ({"total_steps": 16}, "total_steps=16 leaves no learning"),
     ({"compute_dtype": "float16"}, "compute_dtype='float16' is not one of"),
     ({"replay_dtype": "int8"}, "replay_dtype='int8' is not one of 'float32', 'bfloat16'"),
     ({"tau": 1.5}, r"tau=1.5 must lie in \(0, 1\]"),
     ({"entropy_backup": 1.5}, r"entropy_backup=1.5 must lie in \[0, 1\]"),
     ({"num_envs": 0}, "num_envs=0 must be a positive integer"),
     ({"obs_mode": "rgb"}, "obs_mode='rgb' is not one of 'state', 'slots', 'pixels'"),
     ({"obs_mode": "pixels"}, r"obs_mode='pixels' \(raw frames\) is only for the ALGOs"),
     ({"slate_preset": "fast"}, "slate_preset='fast' is not one of 'paper', 'quick'"),
     ({"unseen_eval_episodes": -1}, "unseen_eval_episodes=-1 must be a non-negative"),
     ({"lr_actor": "3e-4"}, "lr_actor='3e-4' must be a number"),
     ({"batch_size": 8.0}, "batch_size=8.0 must be an integer"),
     ({"action_in_edges": "no"}, "action_in_edges='no' must be true or false"),
     ({"action_in_edges": False, "action_in_nodes": False},
      "no model would see the action")],
)
def test_contradictory_configs_are_rejected_before_compiling(overrides, message):
    with pytest.raises(ValueError, match=message):
        make_train(make_config("navigation3x3", "quick", **{**TINY, **overrides}))


def test_unknown_task_preset_and_field_are_named():
    with pytest.raises(ValueError, match="unknown task 'navigation4x4'"):
        make_train(make_config("navigation4x4", "quick", **TINY))
    with pytest.raises(ValueError, match="unknown preset 'fast'; known presets: paper, quick"):
        make_config("navigation3x3", "fast")
    with pytest.raises(ValueError, match=r"unknown config fields \['lr'\]"):
        make_config("navigation3x3", "quick", lr=1e-3)


def test_static_fields_must_agree_when_stacking():
    a = TrainConfig(hidden=8)
    with pytest.raises(ValueError, match="static field hidden differs"):
        stack_configs([a, dataclasses.replace(a, hidden=16)])


def test_config_json_round_trip():
    cfg = make_config("Navigation5x5", "quick", gamma=0.95)
    assert TrainConfig.from_json(cfg.to_json()) == cfg
    with pytest.raises(ValueError, match=r"unknown config fields \['bogus'\]"):
        TrainConfig.from_json('{"bogus": 1}')


def test_evaluation_reports_the_greedy_and_the_sampled_policy(trainer):
    """With an all-zero actor every logit is 0: greedy evaluation always plays action 0, the
    sampled one draws uniformly. Both play side by side in one batch of 2n episodes, greedy
    first: each half must equal that policy run in such a batch on the evaluation's key."""
    from roca_jax.evaluation import run_encoded_episodes

    ts = jax.jit(trainer.init_train_state)(jax.random.key(0), trainer.config)
    actor = jax.tree.map(jnp.zeros_like, ts.actor)
    key = jax.random.key(7)
    out = jax.jit(trainer.evaluate)(actor, key)
    k_both, _ = jax.random.split(key)
    env, params, n = trainer.env, trainer.env_params, trainer.config.eval_episodes
    first_half = jnp.arange(2 * n) < n

    def observe(k, obs, state, prev):
        return obs

    def zero_then_uniform(k, obs):
        drawn = jax.random.categorical(k, jnp.zeros((2 * n, trainer.models.action_size)))
        return jnp.where(first_half, 0, drawn)

    want = run_encoded_episodes(env, params, observe, zero_then_uniform, k_both, 2 * n,
                                int(params.max_steps))
    np.testing.assert_allclose(out["eval_return"], want["return"][:n].mean(), atol=1e-6)
    np.testing.assert_allclose(out["eval_return_std"], want["return"][:n].std(), atol=1e-6)
    np.testing.assert_allclose(out["eval_return_sampled"], want["return"][n:].mean(), atol=1e-6)
    np.testing.assert_allclose(out["eval_success_sampled"], want["success"][n:].mean())
    np.testing.assert_allclose(out["eval_timeout"], want["timed_out"][:n].mean())
    assert int(out["eval_steps"]) == int(want["steps"])
    # the two halves are different policies: action 0 alone never matches uniform play here
    assert not np.allclose(want["return"][:n], want["return"][n:])


def _scan_episodes(env, params, policy, key, n, max_steps):
    """The fixed-length reference for ``run_episodes``: all ``max_steps`` steps by lax.scan."""
    from roca_jax.evaluation import _no_tally, _tally

    k_reset, k_run = jax.random.split(key)
    obs, state = jax.vmap(env.reset_env, in_axes=(0, None))(jax.random.split(k_reset, n), params)

    def body(carry, k):
        obs, state, *tally = carry
        k_act, k_env = jax.random.split(k)
        action = jax.vmap(policy)(jax.random.split(k_act, n), obs, state)
        obs, state, reward, term, trunc, info = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))(
            jax.random.split(k_env, n), state, action, params)
        return (obs, state, *_tally(tuple(tally), reward, term, trunc, info)), None

    (_, _, _, ret, length, success, terminal), _ = jax.lax.scan(
        body, (obs, state, *_no_tally(n)), jax.random.split(k_run, max_steps))
    return {"return": ret, "length": length, "success": success, "timed_out": ~terminal}


def test_tally_tells_a_time_out_from_a_terminal_failure():
    """Four episodes over four steps: one succeeds at step 2, one fails terminally at step 1
    (an Object Reaching distractor), one is truncated at step 4, and one terminates at step
    4, the step the time limit also ends. Only the truncated one timed out; steps after an
    episode's end change nothing."""
    from roca_jax.evaluation import _no_tally, _tally

    term = np.zeros((4, 4), bool)
    trunc = np.zeros((4, 4), bool)
    success = np.zeros((4, 4), bool)
    term[1, 0] = success[1, 0] = True
    term[0, 1] = True
    term[3, 1] = True  # after its end: ignored
    trunc[3, 2] = True
    term[3, 3] = trunc[3, 3] = True
    tally = _no_tally(4)
    for t in range(4):
        tally = _tally(tally, jnp.where(success[t], 1.0, 0.0), jnp.asarray(term[t]),
                       jnp.asarray(trunc[t]), {"is_success": jnp.asarray(success[t])})
    done, ret, length, won, terminal = (np.asarray(x) for x in tally)
    assert done.all()
    assert length.tolist() == [2, 1, 4, 4]
    assert won.tolist() == [True, False, False, False] and ret.tolist() == [1.0, 0, 0, 0]
    assert (~terminal).tolist() == [False, False, True, False]


def test_episodes_stop_when_all_are_done_with_the_fixed_length_results(trainer):
    """Evaluation stops once every episode has ended; what it returns equals a scan over all
    ``max_steps`` steps, for episodes that end early (a random policy on Navigation3x3 often
    finishes) and for a cap that truncates some of them."""
    from roca_jax.evaluation import run_episodes, uniform_random_policy

    env, params = trainer.env, trainer.env_params
    policy = uniform_random_policy(env, params)
    for max_steps in (100, 7):
        key = jax.random.key(max_steps)
        got = jax.jit(lambda k, m=max_steps: run_episodes(env, params, policy, k, 12, m))(key)
        want = jax.jit(lambda k, m=max_steps: _scan_episodes(env, params, policy, k, 12, m))(key)
        for name in ("return", "length", "success", "timed_out"):
            np.testing.assert_array_equal(got[name], want[name])
        # Shapes2D terminates exactly when it succeeds: every other episode timed out
        np.testing.assert_array_equal(got["timed_out"], ~np.asarray(got["success"]))
        lengths = np.asarray(got["length"])
        assert int(got["steps"]) == lengths.max() <= max_steps
        if max_steps == 100:  # some end early and some late: the loop ran to the longest
            assert lengths.min() < lengths.max() < 100 and got["success"].any()
        else:
            assert (lengths == 7).any()


def test_evaluation_reports_the_critics_start_value_beside_the_discounted_return(trainer):
    runner = jax.jit(trainer.init)(jax.random.key(5), trainer.config)
    ts, key = runner.train, jax.random.key(6)
    actor, n = trainer.policy_params(ts), trainer.config.eval_episodes
    with_q = jax.jit(lambda a, c, k: trainer.evaluate(a, k, critic=c))(actor, (ts.wm, ts.values),
                                                                       key)
    plain = jax.jit(trainer.evaluate)(actor, key)
    assert "eval_q_start" not in plain and "eval_discounted_return" not in plain
    for name, value in plain.items():  # the same episodes either way
        np.testing.assert_array_equal(with_q[name], value, err_msg=name)

    # The episodes evaluate plays (its first key), per episode.
    k_both = jax.random.split(key)[0]
    greedy = jnp.arange(2 * n) < n
    play = jax.jit(lambda k, g: trainer.episodes(actor, k, 2 * n, greedy, discount=g))
    undiscounted, first_reward = play(k_both, 1.0), play(k_both, 0.0)
    np.testing.assert_allclose(undiscounted["discounted_return"], undiscounted["return"],
                               rtol=1e-6)
    # gamma = 0 keeps the first step's reward: -0.01 per step, -0.1 more for a blocked move,
    # +1 more for an object moved into the goal.
    got = np.asarray(first_reward["discounted_return"])
    assert np.all(np.min(np.abs(got[:, None] - np.array([-0.01, -0.11, 0.99])), axis=1) < 1e-6)
    episodes = play(k_both, trainer.config.gamma)
    np.testing.assert_allclose(with_q["eval_discounted_return"],
                               episodes["discounted_return"][:n].mean(), rtol=1e-6)
    z = episodes["first"][:n]
    np.testing.assert_array_equal(z, trainer.state_slots(jax.vmap(
        trainer.env.reset_env, in_axes=(0, None))(jax.random.split(jax.random.split(
            k_both, 3)[0], 2 * n), trainer.env_params)[1])[:n])
    a = jnp.argmax(trainer.models.actor.apply(ts.actor, z), axis=-1)
    want = jnp.min(double_q_values(trainer.models, ts.wm, ts.values, z,
                                   action_vector(trainer.models, a), trainer.config.gamma),
                   axis=0).mean()
    np.testing.assert_allclose(with_q["eval_q_start"], want, rtol=1e-5)

    # How the critic ranks every action there: Q of each one-hot action, by hand.
    every = jnp.stack([jnp.min(double_q_values(
        trainer.models, ts.wm, ts.values, z,
        action_vector(trainer.models, jnp.full(n, i)), trainer.config.gamma), axis=0)
        for i in range(trainer.models.action_size)], axis=-1)  # [n, A]
    greedy_q = np.take_along_axis(np.asarray(every), np.asarray(a)[:, None], axis=1)[:, 0]
    spread = np.asarray(every).max(-1) - np.asarray(every).min(-1)
    np.testing.assert_allclose(with_q["eval_q_spread"], spread.mean(), rtol=1e-4)
    np.testing.assert_allclose(with_q["eval_q_greedy_gap"],
                               (np.asarray(every).max(-1) - greedy_q).mean(), rtol=1e-4,
                               atol=1e-6)
    # An untrained critic still tells the actions apart, and ranks the greedy one as one of
    # them: its gap is at most the range.
    assert float(with_q["eval_q_spread"]) > 0
    assert 0 <= float(with_q["eval_q_greedy_gap"]) <= float(with_q["eval_q_spread"])


def test_evaluation_reports_the_world_models_errors_on_the_greedy_episodes(trainer):
    """``eval_*_error``: the world model's errors on the transitions the greedy episodes
    made, per step. By hand: the same 2n episodes (greedy first, then sampled; the
    evaluation's keys) stepped one at a time, each greedy episode's live steps scored with
    the model's own prediction."""
    from roca_jax.losses import predict

    runner = jax.jit(trainer.init)(jax.random.key(5), trainer.config)
    ts, key = runner.train, jax.random.key(6)
    actor, n = trainer.policy_params(ts), trainer.config.eval_episodes
    got = jax.jit(lambda a, c, k: trainer.evaluate(a, k, critic=c))(actor, (ts.wm, ts.values),
                                                                    key)
    env, params, models = trainer.env, trainer.env_params, trainer.models
    k_reset, _, k_run = jax.random.split(jax.random.split(key)[0], 3)
    _, state = jax.vmap(env.reset_env, in_axes=(0, None))(jax.random.split(k_reset, 2 * n),
                                                          params)
    step = jax.jit(jax.vmap(env.step_env, in_axes=(0, 0, 0, None)))
    greedy, done = jnp.arange(2 * n) < n, np.zeros(2 * n, bool)
    sums, steps = {"transition": 0.0, "reward": 0.0, "transition_copy": 0.0}, 0
    for k in jax.random.split(k_run, int(params.max_steps)):
        if done.all():
            break
        k_act, k_env, _ = jax.random.split(k, 3)
        z = trainer.state_slots(state)
        action = trainer.act(actor, z, k_act, greedy=greedy)
        _, state, reward, term, trunc, _ = step(jax.random.split(k_env, 2 * n), state, action,
                                                params)
        next_z = trainer.state_slots(state)
        r_hat, z_hat = predict(models, ts.wm, z, action_vector(models, action))
        for i in np.flatnonzero(~done[:n]):
            sums["transition"] += float(jnp.sum((z_hat[i] - next_z[i]) ** 2))
            sums["reward"] += float((r_hat[i] - reward[i]) ** 2)
            sums["transition_copy"] += float(jnp.sum((next_z[i] - z[i]) ** 2))
            steps += 1
        done |= np.asarray(term | trunc)
    assert steps > n  # the episodes took more than one step each
    for name, total in sums.items():
        np.testing.assert_allclose(got[f"eval_{name}_error"], total / steps, rtol=1e-4,
                                   err_msg=name)
    # An untrained model misses both the moves and the rewards.
    assert float(got["eval_transition_error"]) > 0 and float(got["eval_reward_error"]) > 0


def test_q_action_spread_is_the_candidates_range_and_the_best_ones_lead():
    q_candidates = jnp.array([[0.1, 0.5, 0.3], [2.0, 2.0, 1.0]])
    got = q_action_spread(jnp.array([0.3, 2.5]), q_candidates)
    # ranges 0.4 and 1.0; leads over the greedy action 0.2 and none (it beats them all)
    np.testing.assert_allclose(got["eval_q_spread"], 0.7, rtol=1e-6)
    np.testing.assert_allclose(got["eval_q_greedy_gap"], 0.1, rtol=1e-6)


def test_candidate_actions_are_every_one_hot_or_uniform_draws_in_the_action_box():
    stand_in = SimpleNamespace(models=SimpleNamespace(discrete=True, action_size=4))
    one_hots = Trainer.candidate_actions(stand_in, jax.random.key(0), 3)
    np.testing.assert_array_equal(one_hots, np.broadcast_to(np.eye(4), (3, 4, 4)))
    stand_in.models = SimpleNamespace(discrete=False, action_size=3)
    draws = np.asarray(Trainer.candidate_actions(stand_in, jax.random.key(0), 5))
    assert draws.shape == (5, Q_CANDIDATES, 3)
    assert draws.min() >= -1 and draws.max() <= 1 and draws.std() > 0.4  # uniform: 0.577
