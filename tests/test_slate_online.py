"""``roca_slate_online`` (ROCA:SLATE(online)) at tiny sizes: SLATE starts from the frozen
checkpoint, lives in the train state and takes one pre-training-loss step per update; acting,
storing and evaluation read the current SLATE. A whole tiny SLATE (dVAE, encoder, decoder)
with random parameters stands in for the checkpoint (no compilation to build it).

XLA:CPU compiles slowly (the SLATE gradient step most of all), so the update and the
environment step are compiled once per module, not the whole train step.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from roca_jax import slate
from roca_jax.checkpoint import Checkpointer
from roca_jax.config import make_config
from roca_jax.slate_losses import learning_rates
from roca_jax.trainer import FrameTransition, Trainer, make_train, slate_online_config

SLATE_TINY = dict(resolution=16, num_slots=3, slot_size=8, slot_mlp_hidden=16,
                  num_iterations=1, cnn_channels=8, cnn_layers=1, dvae_channels=8,
                  dvae_hidden_layers=0, vocab_size=8, d_model=16, decoder_blocks=1,
                  decoder_heads=2, dropout=0.0, lr_warmup_steps=100, lr_half_life=1000,
                  tau_steps=100)
RL_TINY = dict(num_slots=3, slot_size=8, hidden=8, num_layers=1, embed_dim=8,
               head_hidden=8, updates_per_step=1, eval_episodes=1, num_envs=2,
               prefill_steps=8, buffer_size=16, batch_size=4, total_steps=32, eval_every=8)


def _leaves_differ(a, b) -> bool:
    return any(bool(jnp.any(x != y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b),
                                                     strict=True))


def _leaves_equal(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y))
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


@pytest.fixture(scope="module")
def encoder():
    """A whole tiny SLATE with random parameters (normal, std 0.1): the 'checkpoint'."""
    config = slate.make_slate_config("navigation5x5", "quick", **SLATE_TINY)
    shapes = jax.eval_shape(lambda: slate.init_params(config, jax.random.key(0)))
    rng = np.random.default_rng(0)
    params = jax.tree.map(
        lambda s: jnp.asarray(0.1 * rng.standard_normal(s.shape), jnp.float32), shapes)
    return slate.SlateEncoder(config, params)


def build(encoder, algo="roca_slate_online", **extra):
    config = make_config("navigation5x5", "quick", algo=algo, obs_mode="slots",
                         **{**RL_TINY, **extra})
    return make_train(config, encoder=encoder, env=envs.make("Navigation5x5", max_steps=3))


@pytest.fixture(scope="module")
def online(encoder):
    return build(encoder)


@pytest.fixture(scope="module")
def run(online):
    """``(runner, ts, metrics, stepped, episode)``: the runner after ``start`` and one
    environment step, the train state after one compiled update on its buffer, and the runner
    with that train state after one more environment step (no episode ends)."""
    c = online.config
    runner, _ = jax.jit(online.start)(jax.random.key(0), c)
    env_step = jax.jit(online.env_step)
    actions = jnp.zeros(c.num_envs, jnp.int32)
    runner, _ = env_step(runner, actions, jax.random.key(1))
    ts, metrics = jax.jit(online.update)(runner.train, runner.buffer, jax.random.key(2), c)
    stepped, episode = env_step(runner.replace(train=ts), actions, jax.random.key(3))
    return runner, ts, jax.tree.map(np.asarray, metrics), stepped, episode


def test_the_algo_fixes_slots_and_frames(encoder, online):
    assert online.config.obs_mode == "slots" and online.config.store_frames
    assert online.slate_online and online.online_slate is not None
    with pytest.raises(ValueError, match="roca_slate_online.*obs_mode='slots'"):
        make_config("navigation5x5", "quick", algo="roca_slate_online",
                    obs_mode="pixels").validate()
    # The schedule held where the warm-up ends: final temperature, post-warm-up rates.
    c, base = online.online_slate, encoder.config
    lrs = learning_rates(base.lr_warmup_steps, base)
    for step in (0, 10, 10_000):
        got = learning_rates(step, c)
        for name, value in lrs.items():
            assert float(got[name]) == pytest.approx(float(value), rel=1e-6)
    assert float(lrs["lr_encoder"]) == pytest.approx(
        base.lr_encoder * 0.5 ** (base.lr_warmup_steps / base.lr_half_life), rel=1e-6)
    assert slate_online_config(base).tau_start == base.tau_final
    # A SLATE with only its encoder (no dVAE / decoder) cannot be fine-tuned.
    part = slate.SlateEncoder(encoder.config, {"params": {
        "encoder": encoder.params["params"]["encoder"]}})
    with pytest.raises(ValueError, match="trains the whole SLATE"):
        build(part)


def test_an_update_trains_slate_from_the_checkpoint(encoder, online, run):
    runner, ts, metrics, _, _ = run
    assert all(np.isfinite(v).all() for v in metrics.values()), metrics
    assert {"critic_loss", "actor_loss", "transition_loss", "slate_loss", "slate_dvae_mse",
            "slate_cross_entropy"} <= set(metrics)
    assert float(metrics["slate_tau"]) == pytest.approx(encoder.config.tau_final)
    # SLATE starts at the checkpoint's params and moves with the first update.
    first = runner.train.extra["slate"]
    assert _leaves_equal(first, encoder.params)
    for part in ("dvae", "encoder", "slot_proj", "decoder"):
        assert _leaves_differ(first["params"][part], ts.extra["slate"]["params"][part]), part
    assert _leaves_differ(runner.train.extra["opt_slate"], ts.extra["opt_slate"])
    assert int(ts.updates) == 1
    # The frozen copy (the trainer's encoder) is untouched, and the frames the SLATE step
    # reads are in the buffer.
    assert online.encoder is encoder
    assert isinstance(runner.buffer.data, FrameTransition)


def test_acting_and_storing_use_the_current_slate(encoder, online, run):
    runner, ts, _, stepped, episode = run
    assert int(episode["episodes"]) == 0  # no reset: slots pre-initialised from the last
    encode = jax.jit(online.encode_frames)
    want = encode(stepped.frames, runner.slots, ts.extra["slate"])
    np.testing.assert_allclose(stepped.slots, want, rtol=1e-5, atol=1e-6)
    frozen = encode(stepped.frames, runner.slots, encoder.params)
    assert not np.allclose(stepped.slots, frozen, rtol=1e-5, atol=1e-6)
    # The stored transition's next slots are the same encoding.
    n = online.config.num_envs
    np.testing.assert_allclose(stepped.buffer.data.transition.next_obs[n:2 * n],
                               stepped.slots, rtol=1e-5, atol=1e-6)
    # Acting and evaluation: the policy params carry the current SLATE, and evaluation
    # encodes with it (the first observation of an evaluation episode is intercepted).
    pp = online.policy_params(ts)
    assert _leaves_equal(pp["slate"], ts.extra["slate"])
    actions = online.act(pp, stepped.slots, jax.random.key(1), greedy=True)
    assert actions.shape == (n,)
    seen = []

    class Seen(Exception):
        pass

    class Spy(Trainer):
        def observe(self, key, frames, prev_slots=None, reset=None, params=None):
            seen.append(params)
            raise Seen

    spy = Spy(**{f.name: getattr(online, f.name) for f in dataclasses.fields(online)})
    with pytest.raises(Seen):
        spy.episodes(pp, jax.random.key(2), 1, True)
    assert _leaves_equal(seen[0], ts.extra["slate"])
    assert _leaves_differ(seen[0], encoder.params)


def test_the_checkpoint_carries_the_online_slate(online, run, tmp_path):
    ts = run[1]
    ckpt = Checkpointer(str(tmp_path / "ckpt"))
    ckpt.save(2, ts)
    back = ckpt.restore(jax.tree.map(jnp.zeros_like, ts))
    assert _leaves_equal(back.extra, ts.extra)


def test_roca_keeps_the_frozen_slate(encoder):
    roca = build(encoder, algo="roca", store_frames=True)
    assert not roca.slate_online and roca.online_slate is None
    # Without running anything: neither the train state nor the updated one holds SLATE
    # parameters (the frozen encoder is a constant of the program).
    key = jax.random.key(0)
    ts = jax.eval_shape(roca.init_train_state, key, roca.config)
    assert ts.extra is None
    n = roca.config.num_envs
    buffer = jax.eval_shape(lambda: roca.buffer.init(roca.example_transition(
        jnp.zeros((n, roca.num_slots, roca.slot_dim)), jnp.zeros((n, 50, 50, 3), jnp.uint8))))
    new, metrics = jax.eval_shape(roca.update, ts, buffer, key, roca.config)
    assert new.extra is None and not any(k.startswith("slate_") for k in metrics)
    paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(new)[0]]
    assert not any("slot_mu" in p or "dvae" in p for p in paths)
    assert roca.policy_params(ts) is ts.actor
