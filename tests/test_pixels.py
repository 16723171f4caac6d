"""ROCA from pixels (``obs_mode="slots"``) at tiny sizes: a randomly initialised tiny SLATE,
tiny graph networks, a few environments.

XLA:CPU compiles the training step slowly (about 10 s here), so each program is compiled once
per module (module-scoped fixtures), the buffer is filled by the training step itself
(:meth:`Trainer.start` instead of :meth:`Trainer.init`, which would compile a second copy of
the environment step for the prefill), and one random SLATE serves both tasks.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from roca_jax import pretrain, slate
from roca_jax.config import TASKS, make_config
from roca_jax.evaluation import unseen_distractor_colors
from roca_jax.trainer import FrameTransition, make_train

#: Only the encoder is used (and initialised).
SLATE_TINY = dict(resolution=16, num_slots=3, slot_size=8, slot_mlp_hidden=16,
                  num_iterations=1, cnn_channels=8, cnn_layers=1, dvae_channels=8,
                  dvae_hidden_layers=0, vocab_size=8, d_model=16, decoder_blocks=1,
                  decoder_heads=2)
DEFAULT_OPTIMISATION = {"xla_backend_optimization_level": 2}
RL_TINY = dict(obs_mode="slots", num_slots=3, slot_size=8, hidden=8, num_layers=1,
               embed_dim=8, head_hidden=8, updates_per_step=1, eval_episodes=2)
NUM_ENVS = 4
STEPS = 9
MAX_STEPS = 3  # every episode is truncated after 3 steps: resets at known steps
#: Steps already taken in each environment's first episode, so resets come at different
#: steps: environment e ends an episode at step t when (t + 1 + OFFSETS[e]) % 3 == 0.
OFFSETS = np.array([0, 1, 2, 0])


@pytest.fixture(scope="module")
def encoder():
    """SLATE's encoder with random parameters (normal, std 0.3; no compilation needed)."""
    config = slate.make_slate_config("navigation5x5", "quick", **SLATE_TINY)
    r = config.resolution
    shapes = jax.eval_shape(lambda: slate.make_model(config).init(
        {"params": jax.random.key(0), "slots": jax.random.key(1)}, jnp.zeros((1, r, r, 3)),
        method=slate.Slate.encode))
    rng = np.random.default_rng(0)
    params = jax.tree.map(
        lambda s: jnp.asarray(0.3 * rng.standard_normal(s.shape), jnp.float32), shapes)
    return slate.SlateEncoder(config, params)


@pytest.fixture(scope="module")
def nav(encoder):
    """Navigation5x5 from pixels, raw frames kept in the buffer, episodes of 3 steps."""
    config = make_config("navigation5x5", "quick", **RL_TINY, num_envs=NUM_ENVS,
                         prefill_steps=32, buffer_size=64, batch_size=8, total_steps=96,
                         eval_every=16, store_frames=True)
    return make_train(config, encoder=encoder,
                      env=envs.make("Navigation5x5", max_steps=MAX_STEPS))


@pytest.fixture(scope="module")
def nav_run(nav):
    """``(compiled train step, runners [STEPS + 1], metrics [STEPS])``: the runner after
    :meth:`Trainer.start` (first episodes advanced by ``OFFSETS``), then after each step."""
    runner, _ = jax.jit(nav.start)(jax.random.key(0), nav.config)
    runner = runner.replace(env_state=runner.env_state.replace(
        step=jnp.asarray(OFFSETS, jnp.int32)))
    step = jax.jit(nav.train_step)
    runners, metrics = [runner], []
    for _ in range(STEPS):
        runner, (m, _) = step(runner, nav.config)
        runners.append(runner)
        metrics.append(m)
    return step, runners, metrics


@pytest.fixture(scope="module")
def encode(nav):
    return jax.jit(nav.encode_frames)


def done_at(t):
    """``[NUM_ENVS]`` bool: which environments finish an episode at step t."""
    return (t + 1 + OFFSETS) % MAX_STEPS == 0


def test_one_compiled_train_step_on_pixels_discrete(nav, nav_run):
    _, runners, metrics = nav_run
    first, last = runners[0], runners[-1]
    assert (nav.num_slots, nav.slot_dim) == (3, 8)
    assert first.slots.shape == (NUM_ENVS, 3, 8) and first.slots.dtype == jnp.float32
    for m in metrics:
        for name, value in m.items():
            assert np.isfinite(np.asarray(value)).all(), name
    assert int(last.train.updates) == STEPS
    assert int(last.env_steps) == int(last.buffer.size) == NUM_ENVS * STEPS
    # The actor learned, SLATE did not: its parameters are not part of the training state.
    moved = jax.tree.map(lambda a, b: bool(jnp.any(a != b)), first.train.actor,
                         last.train.actor)
    assert any(jax.tree.leaves(moved))
    paths = [jax.tree_util.keystr(p) for p, _ in
             jax.tree_util.tree_flatten_with_path(last.train)[0]]
    assert not any("slot_mu" in p or "slot_attention" in p for p in paths)


def test_the_same_key_gives_the_same_step(nav, nav_run):
    step, runners, _ = nav_run
    again, _ = step(runners[2], nav.config)
    for a, b in zip(jax.tree.leaves(again), jax.tree.leaves(runners[3]), strict=True):
        if jnp.issubdtype(a.dtype, jax.dtypes.prng_key):
            a, b = jax.random.key_data(a), jax.random.key_data(b)
        np.testing.assert_array_equal(a, b)


def test_buffer_holds_slots_actions_rewards_next_slots_flags_and_frames(nav_run):
    _, runners, _ = nav_run
    data = runners[-1].buffer.data
    assert isinstance(data, FrameTransition)
    tr = data.transition
    assert tr.obs.shape == tr.next_obs.shape == (64, 3, 8) and tr.obs.dtype == jnp.float32
    assert tr.action.shape == (64,) and tr.action.dtype == jnp.int32
    assert tr.reward.dtype == tr.terminated.dtype == jnp.float32
    assert data.frames.shape == data.next_frames.shape == (64, 50, 50, 3)
    assert data.frames.dtype == jnp.uint8
    rows = NUM_ENVS * STEPS
    t = np.arange(rows) // NUM_ENVS  # row r is step t of environment r % NUM_ENVS
    e = np.arange(rows) % NUM_ENVS
    obs, nxt = np.asarray(tr.obs[:rows]), np.asarray(tr.next_obs[:rows])
    frames, next_frames = np.asarray(data.frames[:rows]), np.asarray(data.next_frames[:rows])
    assert (np.asarray(tr.terminated[:rows]) == 0).all()  # 4 objects need 4+ steps to finish
    assert (np.asarray(tr.action[:rows]) < 16).all()
    done = (t + 1 + OFFSETS[e]) % MAX_STEPS == 0
    following = np.arange(rows - NUM_ENVS)  # rows that have a row t + 1 of the same env
    cont, ends = following[~done[following]], following[done[following]]
    assert len(cont) and len(ends)
    # Within an episode the next slots of row t are the slots of row t + 1, bit for bit.
    np.testing.assert_array_equal(nxt[cont], obs[cont + NUM_ENVS])
    np.testing.assert_array_equal(next_frames[cont], frames[cont + NUM_ENVS])
    # At an episode end they are the finished episode's last frame, not the next one's first.
    assert all((next_frames[r] != frames[r + NUM_ENVS]).any() for r in ends)
    assert all((nxt[r] != obs[r + NUM_ENVS]).any() for r in ends)


def test_the_slot_chain_across_steps_and_resets(nav, nav_run, encode):
    """At every step t, per environment: the stored slots are the runner's slots of t; the
    next slots are the finished frame encoded from the slots of t; the slots carried to t + 1
    are those next slots, except after a reset: the new episode's first frame encoded from
    SLATE's random initialisation, drawn from the step's key."""
    _, runners, _ = nav_run
    data = runners[-1].buffer.data
    tr = data.transition
    for t in range(STEPS):
        before, after = runners[t], runners[t + 1]
        rows = np.arange(t * NUM_ENVS, (t + 1) * NUM_ENVS)
        done = done_at(t)
        np.testing.assert_array_equal(tr.obs[rows], before.slots)
        np.testing.assert_array_equal(data.frames[rows], before.frames)
        np.testing.assert_allclose(tr.next_obs[rows], encode(data.next_frames[rows],
                                                             before.slots), atol=1e-5)
        slots = np.asarray(after.slots)
        np.testing.assert_array_equal(slots[~done], np.asarray(tr.next_obs[rows])[~done])
        if done.any():
            # Trainer.train_step splits the runner key into (key, act, step, update) and
            # env_step splits the step key into (environments, fresh slots).
            k_step = jax.random.split(before.key, 4)[2]
            fresh = nav.fresh_slots(jax.random.split(k_step)[1], NUM_ENVS)
            np.testing.assert_allclose(slots[done], np.asarray(
                encode(after.frames, fresh))[done], atol=1e-5)
            from_previous = np.asarray(encode(after.frames, before.slots))
            assert not np.allclose(slots[done], from_previous[done], atol=1e-3)
    # The pre-initialisation matters: the same frames from other slots give other slots.
    rows = np.arange(NUM_ENVS)
    other = encode(data.next_frames[rows], jnp.roll(tr.obs[rows], 1, axis=1))
    assert not np.allclose(tr.next_obs[rows], other, atol=1e-3)


def test_evaluation_episodes_run_on_slots(nav, nav_run):
    _, runners, _ = nav_run
    out = jax.jit(lambda a, k: nav.episodes(a, k, 3, True))(runners[-1].train.actor,
                                                           jax.random.key(5))
    assert out["return"].shape == (3,) and np.isfinite(np.asarray(out["return"])).all()
    assert (np.asarray(out["length"]) == MAX_STEPS).all()  # truncated after 3 steps


@pytest.fixture(scope="module")
def reaching(encoder):
    env = envs.make("ObjectReaching", image_size=16, supersample=1, placement_draws=8)
    config = make_config("object_reaching", "quick", **RL_TINY, num_envs=2, prefill_steps=8,
                         buffer_size=16, batch_size=4, total_steps=32, eval_every=8)
    trainer = make_train(config, encoder=encoder, env=env)
    runner, _ = jax.jit(trainer.start)(jax.random.key(0), trainer.config)
    # XLA:CPU at backend optimisation level 0 (tests/conftest.py) turns this step's actor
    # update into NaN, which levels 1 and 2 compute finite and equal; it is compiled at the
    # default level here.
    step = jax.jit(trainer.train_step, compiler_options=DEFAULT_OPTIMISATION)
    metrics = []
    for _ in range(3):
        runner, (m, _) = step(runner, trainer.config)
        metrics.append(m)
    return trainer, runner, metrics


def test_one_compiled_train_step_on_pixels_continuous(reaching):
    trainer, after, metrics = reaching
    assert not trainer.models.discrete and trainer.models.action_size == 3
    assert trainer.config.target_entropy == -3.0
    assert trainer.target_entropy(trainer.config) == -3.0
    assert trainer.config.init_alpha == 1.0
    np.testing.assert_allclose(metrics[0]["alpha"], 1.0)  # alpha before the first update
    for m in metrics:
        for name, value in m.items():
            assert np.isfinite(np.asarray(value)).all(), name
    tr = after.buffer.data
    assert tr.action.shape == (16, 3) and tr.action.dtype == jnp.float32
    assert int(after.buffer.size) == 6
    actions = np.asarray(tr.action[:6])
    assert (np.abs(actions) <= 1).all() and np.unique(actions).size == actions.size
    assert tr.obs.shape == tr.next_obs.shape == (16, 3, 8)
    np.testing.assert_array_equal(tr.next_obs[:2], tr.obs[2:4])  # no episode ended
    assert int(after.train.updates) == 3


def test_per_row_greedy_actions_mix_the_mean_and_the_sample(reaching):
    """Evaluation plays greedy and sampled episodes in one batch: a per-row ``greedy`` gives
    ``tanh(mean)`` in its rows and, in the others, what sampling with the same key gives."""
    trainer, after, _ = reaching
    slots = after.buffer.data.obs[:4].astype(jnp.float32)
    actor, key = after.train.actor, jax.random.key(3)
    mixed = trainer.act(actor, slots, key, greedy=jnp.array([True, False, True, False]))
    best = trainer.act(actor, slots, key, greedy=True)
    drawn = trainer.act(actor, slots, key, greedy=False)
    assert mixed.shape == (4, 3)
    np.testing.assert_array_equal(mixed[::2], best[::2])
    np.testing.assert_array_equal(mixed[1::2], drawn[1::2])
    assert not np.allclose(best[1::2], drawn[1::2])


def test_unseen_distractor_colours_are_the_other_schemes_distractors():
    from envs.object_reaching import BGYR, ObjectReachingParams

    voyc = ObjectReachingParams()
    bgyr = voyc.replace(target_color=jnp.asarray(BGYR[0]), distractor_colors=jnp.asarray(BGYR[1]))
    np.testing.assert_allclose(unseen_distractor_colors(voyc), [[0, 0.502, 0], [1, 0, 0]])
    np.testing.assert_allclose(unseen_distractor_colors(bgyr), [[1, 0.647, 0], [0, 1, 1]])
    assert unseen_distractor_colors(envs.make("Navigation5x5")[1]) is None


@pytest.mark.parametrize("task,paper,quick", [
    ("navigation5x5", (6, 64), (6, 32)), ("pushing_no_agent5x5", (6, 64), (6, 32)),
    ("navigation10x10", (9, 64), (9, 32)), ("navigation5x5_multi_shape", (6, 64), (6, 32)),
    ("navigation5x5_multi_color", (6, 64), (6, 32)), ("object_reaching", (10, 192), (10, 32)),
    ("object_reaching_bgyr", (10, 192), (10, 32))])
def test_every_paper_task_has_a_paper_and_a_quick_preset(task, paper, quick):
    for preset, sizes in (("paper", paper), ("quick", quick)):
        c = make_config(task, preset, obs_mode="slots")
        assert (c.num_slots, c.slot_size, c.slate_preset) == (*sizes, preset)
        if TASKS[c.task]["action_space"] == "continuous":
            assert (c.target_entropy, c.init_alpha) == (-3.0, 1.0)
            # Rewards only in both presets (config.CONTINUOUS); an override restores eq. 2.
            assert c.entropy_backup == 0.0
            assert make_config(task, preset, entropy_backup=1.0).entropy_backup == 1.0
        else:
            assert c.init_alpha == (0.005 if preset == "paper" else 0.01)
            # The paper preset's discrete critics back up rewards only (config.PAPER_DISCRETE);
            # the quick preset keeps eq. 2, and an override wins over either.
            assert c.entropy_backup == (0.0 if preset == "paper" else 1.0)
            assert make_config(task, preset, entropy_backup=1.0).entropy_backup == 1.0
    # The quick run from frames is shorter than from object vectors (it must finish in
    # minutes on a 2-core CPU); the paper's run is the same from either.
    quick_frames, quick_state = (make_config(task, "quick", obs_mode=m) for m in ("slots",
                                                                                   "state"))
    assert (quick_frames.total_steps, quick_frames.eval_every) == (8_000, 2_000)
    assert quick_state.total_steps == 30_000
    assert make_config(task, "paper", obs_mode="slots").total_steps == make_config(
        task, "paper", obs_mode="state").total_steps
    p = make_config(task, "paper")
    # The paper's gamma 0.99, but 0.95 for Object Reaching in both presets (config.CONTINUOUS),
    # where ROCA at 0.99 learns the task and loses it again; an override restores 0.99.
    continuous = TASKS[p.task]["action_space"] == "continuous"
    assert (p.gamma, p.buffer_size, p.batch_size, p.tau, p.lr_actor, p.prefill_steps,
            p.num_envs, p.updates_per_step) == (0.95 if continuous else 0.99, 10**6, 128,
                                                0.005, 3e-4, 5000, 16, 1)
    assert make_config(task, "quick").gamma == (0.95 if continuous else 0.99)
    assert make_config(task, "paper", gamma=0.99).gamma == 0.99


def test_preset_action_spaces_match_the_environments():
    for task, facts in TASKS.items():
        if facts["action_space"] == "discrete":
            assert envs.make(task)[0].num_actions == facts["action_size"], task


def test_unknown_task_and_bad_obs_mode_are_named_with_the_allowed_values():
    with pytest.raises(ValueError, match=r"unknown task 'navigation4x4'; known tasks: "
                       r"Navigation3x3, Navigation5x5"):
        make_train(make_config("navigation4x4", "quick", obs_mode="slots"))
    with pytest.raises(ValueError, match=r"obs_mode='rgb' is not one of 'state', 'slots', "
                       r"'pixels'"):
        make_train(make_config("navigation5x5", "quick", obs_mode="rgb"))
    with pytest.raises(ValueError, match=r"obs_mode='pixels' \(raw frames\) is only for"):
        make_train(make_config("navigation5x5", "quick", obs_mode="pixels"))


def test_the_trainer_can_set_the_slate_pre_initialised_iterations(nav):
    assert nav.encoder.config.preinit_iterations == 0  # the encoder's own setting
    trainer = make_train(nav.config.replace(slate_preinit_iterations=1), encoder=nav.encoder)
    assert trainer.encoder.config.preinit_iterations == 1
    assert trainer.encoder.params is nav.encoder.params
    with pytest.raises(ValueError, match="slate_preinit_iterations=-2 must be a non-negative"):
        make_train(nav.config.replace(slate_preinit_iterations=-2), encoder=nav.encoder)


def test_the_trainer_can_encode_with_bfloat16_convolutions(nav, nav_run, encode):
    trainer = make_train(nav.config.replace(slate_conv_dtype="bfloat16"), encoder=nav.encoder)
    assert trainer.encoder.config.conv_dtype == "bfloat16"
    assert nav.encoder.config.conv_dtype == "float32"  # the encoder's own setting
    runner = nav_run[1][2]
    fp32 = np.asarray(encode(runner.frames, runner.slots))
    bf16 = np.asarray(jax.jit(trainer.encode_frames)(runner.frames, runner.slots))
    assert bf16.dtype == np.float32 and not np.array_equal(bf16, fp32)
    np.testing.assert_allclose(bf16, fp32, atol=0.05 * np.abs(fp32).max())
    with pytest.raises(ValueError, match="slate_conv_dtype='float16' is not one of"):
        make_train(nav.config.replace(slate_conv_dtype="float16"), encoder=nav.encoder)


def test_ocrl_encodes_with_the_trainers_conv_dtype_too(nav, nav_run, monkeypatch):
    """``--algo ocrl`` reads the frozen SLATE through the same settings as ROCA, so that an
    ablation figure's runs with ``slate_conv_dtype=bfloat16`` all encode alike."""
    from roca_jax import ocrl_cli
    from roca_jax.trainer import with_frozen_encoder_settings

    monkeypatch.setattr(slate.SlateEncoder, "from_run_dir",
                        classmethod(lambda cls, run_dir: nav.encoder))
    config = nav.config.replace(algo="ocrl", slate_conv_dtype="bfloat16")
    encode_fn = ocrl_cli.encoder_fn(config, nav.env, nav.env_params, "unused")
    frames, key = nav_run[1][2].frames, jax.random.key(3)
    ours = np.asarray(encode_fn(frames, None, key))
    bf16 = with_frozen_encoder_settings(nav.encoder, config)
    assert bf16.config.conv_dtype == "bfloat16" and nav.encoder.config.conv_dtype == "float32"
    np.testing.assert_array_equal(ours, np.asarray(bf16(frames, key)))
    assert not np.array_equal(ours, np.asarray(nav.encoder(frames, key)))


def test_fresh_slots_run_the_full_iterations_when_pre_initialised_ones_run_fewer(
        nav, nav_run, encoder):
    """``slate_preinit_iterations=1`` with a 2-iteration SLATE: frames started from the last
    slots run one iteration, frames of a new episode (started from fresh slots) the full two,
    in the training step's encoding and in the evaluation's ``observe`` alike."""
    two = dataclasses.replace(encoder, config=encoder.config.replace(num_iterations=2))
    tr = make_train(nav.config.replace(slate_preinit_iterations=1), encoder=two,
                    env=envs.make("Navigation5x5", max_steps=MAX_STEPS))
    full = jax.jit(lambda f, s: slate.encode(two.params, f, None, s, config=two.config))
    one = jax.jit(lambda f, s: slate.encode(two.params, f, None, s,
                                            config=two.config.replace(num_iterations=1)))
    _, runners, _ = nav_run
    t = 1
    done = done_at(t)
    assert done.any() and not done.all()
    before, key = runners[t], jax.random.key(7)
    after, _ = jax.jit(tr.env_step)(before, jnp.zeros(NUM_ENVS, jnp.int32), key)
    fresh = tr.fresh_slots(jax.random.split(key)[1], NUM_ENVS)
    slots = np.asarray(after.slots)
    np.testing.assert_allclose(slots[done], np.asarray(full(after.frames, fresh))[done],
                               atol=1e-5)
    np.testing.assert_allclose(slots[~done], np.asarray(one(after.frames, before.slots))[~done],
                               atol=1e-5)
    assert not np.allclose(slots[done], np.asarray(one(after.frames, fresh))[done], atol=1e-3)
    # observe: no previous slots (an evaluation's first frames), or a reset mask
    frames, k = after.frames, jax.random.key(8)
    start = tr.fresh_slots(k, NUM_ENVS)
    np.testing.assert_allclose(jax.jit(tr.observe)(k, frames), full(frames, start), atol=1e-5)
    reset = jnp.asarray([True, False, False, True])
    got = np.asarray(jax.jit(tr.observe)(k, frames, before.slots, reset))
    keep = ~np.asarray(reset)
    np.testing.assert_allclose(got[~keep], np.asarray(full(frames, start))[~keep], atol=1e-5)
    np.testing.assert_allclose(got[keep], np.asarray(one(frames, before.slots))[keep],
                               atol=1e-5)


@pytest.mark.parametrize("rows", [1, 2, 4])
def test_new_episodes_first_frames_are_encoded_a_few_rows_at_a_time(nav, nav_run, encode,
                                                                     rows):
    """Only the rows of ended episodes are encoded (from fresh slots), ``rows`` per call:
    with 3 of 4 ended that is 3, 2 or 1 calls, with the same slots as encoding them all."""
    trainer = make_train(nav.config.replace(reset_encode_rows=rows), encoder=nav.encoder)
    runner = nav_run[1][4]
    frames, kept = runner.frames, runner.slots
    fresh = trainer.fresh_slots(jax.random.key(2), NUM_ENVS)
    every = np.asarray(encode(frames, fresh))
    first = jax.jit(trainer.first_slots)
    for done in ([True, False, True, True], [False] * 4, [True] * 4):
        done = np.asarray(done)
        got = np.asarray(first(frames, fresh, jnp.asarray(done), kept))
        np.testing.assert_allclose(got[done], every[done], atol=1e-5)
        np.testing.assert_array_equal(got[~done], np.asarray(kept)[~done])
    # vmapped members (seeds) with different numbers of resets: each as on its own
    dones = jnp.asarray([[True, False, True, True], [False, True, False, False]])
    both = jax.jit(jax.vmap(trainer.first_slots))(
        jnp.stack([frames] * 2), jnp.stack([fresh] * 2), dones, jnp.stack([kept] * 2))
    for m in range(2):
        np.testing.assert_allclose(both[m], first(frames, fresh, dones[m], kept), atol=1e-6)
    with pytest.raises(ValueError, match="reset_encode_rows=0 must be a positive integer"):
        make_train(nav.config.replace(reset_encode_rows=0), encoder=nav.encoder)


def test_a_slate_of_other_sizes_is_refused(nav):
    config = nav.config.replace(num_slots=6)
    with pytest.raises(ValueError, match="SLATE encoder has num_slots=3 but the config "
                       "expects 6"):
        make_train(config, encoder=nav.encoder)


def test_a_missing_slate_is_pre_trained_first(tmp_path, monkeypatch, capsys):
    """The command line's look-up: no checkpoint -> says so, pre-trains (with the config's
    SLATE preset), then uses the new run folder."""
    from roca_jax import train

    places = [str(tmp_path / "pretrained" / "ObjectReaching"),
              str(tmp_path / "checkpoints" / "ObjectReaching")]
    monkeypatch.setattr(pretrain, "checkpoint_candidates", lambda task, preset=None: places)
    monkeypatch.setattr(pretrain, "default_run_dir", lambda task, preset=None: places[1])
    calls = []

    def fake_pretrain(argv):
        calls.append(argv)
        (tmp_path / "checkpoints" / "ObjectReaching" / "params" / "1").mkdir(parents=True)
        run = tmp_path / "checkpoints" / "ObjectReaching"
        (run / "config.json").write_text('{"preset": "quick"}')
        (run / "summary.json").write_text("{}")  # what a finished pre-training leaves

    monkeypatch.setattr(pretrain, "main", fake_pretrain)
    found = train.find_or_pretrain_slate(make_config("object_reaching", "quick",
                                                     obs_mode="slots"))
    assert found == places[1]
    assert calls == [["--task", "ObjectReaching", "--preset", "quick", "--run-dir", places[1]]]
    assert "no pre-trained SLATE for ObjectReaching" in capsys.readouterr().out
    # Found now: no second pre-training.
    assert train.find_or_pretrain_slate(make_config("object_reaching", "quick")) == places[1]
    assert len(calls) == 1
