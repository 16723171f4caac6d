"""Every ``--algo`` through the one trainer at tiny sizes: a compiled update with finite
losses, and each variant's distinguishing mechanism where tests/test_variants.py does not
already cover it (there the models and losses are tested on their own).

XLA:CPU compiles slowly, so the update (the part that differs between ALGOs) is compiled once
per ALGO on a replay buffer filled with random transitions of the right shapes, rather than
the whole loop; ``test_trainer``/``test_pixels`` cover the loop itself for ROCA, and one
full compiled train step here runs a direct-Q ALGO (acting through its own actor).
"""

import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from roca_jax.cli import host_cpu
from roca_jax.config import ALGOS, ALGOS_NOT_WIRED, TrainConfig, make_config
from roca_jax.train import main
from roca_jax.trainer import make_train

TINY = dict(num_envs=2, prefill_steps=8, buffer_size=16, batch_size=4, total_steps=32,
            eval_every=8, eval_episodes=1, hidden=8, num_layers=1, embed_dim=8, head_hidden=8,
            updates_per_step=1)
PIXEL = {"sac_cnn": {}, "roca_cswm": dict(num_slots=3, slot_size=4, batch_size=4)}
#: ``roca_slate_online`` needs a whole SLATE (a checkpoint): tests/test_slate_online.py.
SAC_ALGOS = [a for a in ALGOS if a not in ALGOS_NOT_WIRED
             and a not in ("ocrl", "roca_slate_online")]
#: ``roca_no_tuning`` is ROCA's update program with another number (its target entropy,
#: checked below), so compiling it again would test nothing new.
UPDATED_ALGOS = [a for a in SAC_ALGOS if a != "roca_no_tuning"]


def build(algo):
    if algo in PIXEL:
        config = make_config("navigation5x5", "quick", algo=algo, obs_mode="pixels",
                             **{**TINY, **PIXEL[algo]})
        return make_train(config, env=envs.make("Navigation5x5", max_steps=3))
    config = make_config("navigation3x3", "quick", algo=algo, obs_mode="state", **TINY)
    return make_train(config, env=envs.make("Navigation3x3", max_steps=3))


def random_buffer(trainer, key):
    """The trainer's buffer filled with random transitions of its observation shapes."""
    c = trainer.config
    shape = trainer.frame_shape or (trainer.num_slots, trainer.slot_dim)
    k_obs, k_next, k_act, k_rew = jax.random.split(key, 4)
    if trainer.raw_pixels:
        def obs(k):
            return jax.random.randint(k, (c.num_envs, *shape), 0, 256).astype(jnp.uint8)
    else:
        def obs(k):
            return jax.random.normal(k, (c.num_envs, *shape))
    example = trainer.example_transition(obs(k_obs))
    state = trainer.buffer.init(example)
    for i in range(c.prefill_steps // c.num_envs):
        k = jax.random.fold_in(key, i)
        ks = jax.random.split(k, 4)
        action = jax.random.randint(ks[2], (c.num_envs,), 0, trainer.models.action_size)
        tr = example.replace(obs=obs(ks[0]), next_obs=obs(ks[1]), action=action,
                             reward=jax.random.normal(ks[3], (c.num_envs,)),
                             terminated=jnp.zeros(c.num_envs))
        state = trainer.buffer.add(state, tr)
    return state


@pytest.fixture(scope="module")
def updated():
    """ALGO -> (trainer, train state before, train state after one compiled update, metrics)."""
    out = {}
    for algo in UPDATED_ALGOS:
        trainer = build(algo)
        key = jax.random.key(0)
        ts = jax.jit(trainer.init_train_state)(key, trainer.config)
        buffer = random_buffer(trainer, key)
        new, metrics = jax.jit(trainer.update)(ts, buffer, key, trainer.config)
        out[algo] = trainer, ts, new, jax.tree.map(np.asarray, metrics)
    return out


@pytest.mark.parametrize("algo", UPDATED_ALGOS)
def test_every_algo_updates_with_finite_losses(updated, algo):
    trainer, ts, new, metrics = updated[algo]
    losses = [k for k in metrics if k.endswith("_loss")]
    assert "critic_loss" in losses and "actor_loss" in losses
    assert all(np.isfinite(v).all() for v in metrics.values()), metrics
    assert int(new.updates) == 1
    changed = jax.tree.map(lambda a, b: bool(jnp.any(a != b)), ts.actor, new.actor)
    assert any(jax.tree.leaves(changed))
    if trainer.direct_q:
        assert new.wm == {} and "transition_loss" not in metrics
    else:
        assert np.isfinite(metrics["transition_loss"])


def test_roca_no_tuning_target_entropy(updated):
    trainer = build("roca_no_tuning")
    assert trainer.config.target_entropy_coef == pytest.approx(0.98)
    assert trainer.target_entropy(trainer.config) == pytest.approx(0.98 * math.log(4), rel=1e-6)
    roca = updated["roca"][0]
    assert roca.target_entropy(roca.config) == pytest.approx(0.3 * math.log(4))
    with pytest.raises(ValueError, match="roca_no_tuning.*target_entropy_coef=0.98"):
        make_config("navigation3x3", "quick", algo="roca_no_tuning",
                    target_entropy_coef=0.5).validate()


def _edges_and_out(trainer, params, z, a):
    out, state = trainer.models.transition.apply(params, z, a, capture_intermediates=True)
    return state["intermediates"]["gnn"]["edge_in"]["__call__"][0], out


@pytest.mark.parametrize("algo", ["roca", "roca_no_action_edge", "roca_no_action_node"])
def test_action_switches_reach_the_world_model(updated, algo):
    trainer, ts = updated[algo][:2]
    assert trainer.models.transition.action_in_edges == (algo != "roca_no_action_edge")
    assert trainer.models.reward.action_in_nodes == (algo != "roca_no_action_node")
    z = jax.random.normal(jax.random.key(1), (2, trainer.num_slots, trainer.slot_dim))
    a1, a2 = jax.nn.one_hot(jnp.array([0, 1]), 4), jax.nn.one_hot(jnp.array([2, 3]), 4)
    e1, out1 = _edges_and_out(trainer, ts.wm["transition"], z, a1)
    e2, out2 = _edges_and_out(trainer, ts.wm["transition"], z, a2)
    # No action in the edges: perturbing it leaves the edge model unchanged.
    assert np.allclose(e1, e2) == (algo == "roca_no_action_edge")
    assert not np.allclose(out1, out2)  # the action still enters somewhere
    # The node model's input width: slot + message (+ action).
    kernel = ts.wm["transition"]["params"]["gnn"]["node_mlp"]
    first = kernel[sorted(kernel)[0]]["kernel"]
    extra = 0 if algo == "roca_no_action_node" else 4
    assert first.shape[0] == trainer.slot_dim + 8 + extra


def test_pixel_algos_keep_frames_and_online_encoders(updated):
    cnn, ts, new, _ = updated["sac_cnn"]
    assert cnn.config.obs_mode == "pixels" and cnn.frame_shape == (50, 50, 3)
    # The CNN encoder is trained by the critic loss; its target follows by Polyak.
    assert any(jax.tree.leaves(jax.tree.map(lambda a, b: bool(jnp.any(a != b)),
                                            ts.values["encoder"], new.values["encoder"])))
    assert set(new.target_values) == {"encoder", "q"}
    cswm, ts, new, metrics = updated["roca_cswm"]
    assert "contrastive_loss" in metrics
    assert ts.extra is not None  # BatchNorm running averages in the runner state
    assert any(jax.tree.leaves(jax.tree.map(lambda a, b: bool(jnp.any(a != b)),
                                            ts.extra, new.extra)))
    frames = jnp.zeros((2, *cswm.frame_shape), jnp.uint8)
    actions = cswm.act(cswm.policy_params(new), frames, jax.random.key(0), greedy=True)
    assert actions.shape == (2,)
    # The hinge's margin is a config number (the same compiled update): a margin of 50 puts
    # every negative inside it, so the hinge is about 50 minus the negatives' energy.
    key = jax.random.key(0)
    wide = jax.jit(cswm.update)(ts, random_buffer(cswm, key), key,
                                cswm.config.replace(cswm_margin=50.0))[1]
    assert float(wide["contrastive_loss"]) > float(metrics["contrastive_loss"]) + 40


def test_srics_adds_its_kl_terms(updated):
    metrics = updated["roca_sparse_srics"][3]
    assert {"kl_transition", "kl_reward", "kl_value", "kl_actor"} <= set(metrics)


def test_a_direct_q_algo_runs_the_compiled_loop():
    trainer = build("sac_gnn_slate")
    step = jax.jit(lambda k, c: trainer.train_step(trainer.start(k, c)[0], c))
    runner, (metrics, episode) = step(jax.random.key(0), trainer.config)
    assert all(np.isfinite(np.asarray(v)) for v in metrics.values())
    assert int(runner.env_steps) == trainer.config.num_envs


def test_unknown_and_unwired_algos_are_refused(capsys):
    with pytest.raises(ValueError, match="algo='bogus' is not one of 'roca'.*'ocrl'"):
        TrainConfig(algo="bogus").validate()
    with pytest.raises(SystemExit):
        main(["--task", "navigation3x3", "--algo", "bogus"])
    assert "invalid choice: 'bogus'" in capsys.readouterr().err
    for algo in ALGOS_NOT_WIRED:
        with pytest.raises(ValueError, match="not wired yet"):
            make_config("navigation3x3", "quick", algo=algo).validate()
    with pytest.raises(SystemExit):
        main(["--task", "navigation5x5", "--algo", "sac_cnn", "--obs", "state"])
    assert "needs --obs pixels" in capsys.readouterr().err


def test_help_lists_every_algo(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    for name, description in ALGOS.items():
        assert name in text and description.split()[0] in text


def test_ocrl_from_the_command_line_writes_the_run_folder(tmp_path, capsys):
    """40 steps in evaluation intervals of 16 round up to 48 (as the SAC trainer rounds);
    a passed time limit stops after the first, checkpointed; --resume with another
    --ppo-set is refused, with the same arguments it finishes the run."""
    run_dir = tmp_path / "ocrl"
    args = ["--task", "navigation3x3", "--algo", "ocrl", "--obs", "state", "--preset",
            "quick", "--steps", "40", "--run-dir", str(run_dir),
            "--set", "eval_every=16", "--set", "eval_episodes=2",
            "--ppo-set", "num_envs=2", "--ppo-set", "num_steps=8", "--ppo-set", "minibatch_size=8",
            "--ppo-set", "update_epochs=1", "--ppo-set", "d_model=8",
            "--ppo-set", "num_heads=2", "--ppo-set", "ffn_dim=8",
            "--ppo-set", "head_hidden=8"]
    # The rollout is the PPO config's: the SAC preset's --set num_envs would be ignored.
    with pytest.raises(SystemExit) as stop:
        main([*args, "--set", "num_envs=2"])
    assert stop.value.code == 2
    assert "use --ppo-set num_envs=N (default 4), not --set num_envs" in (
        capsys.readouterr().err)
    assert main([*args, "--time-limit", "1e-6"])["stopped_at"] == 1
    saved = json.load(open(run_dir / "config.json"))
    assert {k: saved["ppo_config_resolved"][k] for k in ("num_envs", "num_steps")} == {
        "num_envs": 2, "num_steps": 8}
    with pytest.raises(SystemExit) as stop:
        main([*args, "--resume", "--ppo-set", "update_epochs=2"])
    assert stop.value.code == 2
    assert "--ppo-set update_epochs=2 differs from it" in capsys.readouterr().err
    summary = main([*args, "--resume"])
    assert summary["algo"] == "ocrl"
    assert {"checkpoints", "config.json", "eval_curve.png", "metrics.jsonl"} <= set(
        p.name for p in run_dir.iterdir())
    rows = [json.loads(line) for line in open(run_dir / "metrics.jsonl")]
    assert [r["env_steps"] for r in rows] == [16, 32, 48]
    assert all(np.isfinite(r["eval_return"]) and np.isfinite(r["value_loss"]) for r in rows)
    # The closing figures include the success rate, as the SAC trainer's do (no unseen
    # colours: Navigation has no distractors).
    assert summary["final_eval_success_mean"] == pytest.approx(rows[-1]["eval_success"])
    assert summary["final_eval_success_std"] == 0.0 and (
        "final_eval_success_unseen_mean" not in summary)
    assert (f"final success rate {rows[-1]['eval_success']:.3f} +- 0.000"
            in capsys.readouterr().out)
    saved = json.load(open(run_dir / "config.json"))
    assert saved["config"]["algo"] == "ocrl" and saved["host_cpu"] == host_cpu()
    # The finished run's PPO parameters replay with roca_jax.evaluate, as its last
    # checkpoint's do, and the same seed twice gives the same numbers.
    from roca_jax import evaluate

    assert os.listdir(run_dir / "policy") == ["3"]
    replay = evaluate.main(["--run-dir", str(run_dir), "--episodes", "3", "--seed", "1"])
    assert replay["algo"] == "ocrl" and replay["source"] == "policy saved after evaluation 3"
    (member,) = replay["members"]
    assert set(member) == {"member", "seed", "eval_return", "eval_success",
                           "eval_return_sampled", "eval_success_sampled", "eval_timeout"}
    assert member["eval_success"] * 3 == pytest.approx(round(member["eval_success"] * 3))
    again = evaluate.main(["--run-dir", str(run_dir), "--episodes", "3", "--seed", "1",
                           "--checkpoint"])
    assert again["source"] == "checkpoint 3" and again["members"] == replay["members"]
    # A copy of the run pools with it into one program: the same PPO settings and encoder.
    import shutil

    shutil.copytree(run_dir, tmp_path / "copy")
    pooled = evaluate.main(["--run-dir", str(run_dir), "--run-dir", str(tmp_path / "copy"),
                            "--episodes", "3", "--seed", "1"])
    assert pooled["programs"] == 1 and [m["seed"] for m in pooled["members"]] == [0, 0]


def test_an_ocrl_run_from_slots_moved_to_another_folder_resumes_with_the_same_numbers(
        tmp_path, capsys):
    """The GPU calls carry an ocrl run's state (no replay buffer) from one machine to the
    next: a run folder whose recorded SLATE path is missing resumes with the task's
    committed encoder, says so, and gives the numbers of a run never stopped."""
    import shutil

    args = ["--task", "navigation5x5", "--algo", "ocrl", "--preset", "quick", "--steps", "32",
            "--set", "eval_every=16", "--set", "eval_episodes=2",
            "--ppo-set", "num_envs=2", "--ppo-set", "num_steps=8", "--ppo-set", "minibatch_size=8",
            "--ppo-set", "update_epochs=1", "--ppo-set", "d_model=8",
            "--ppo-set", "num_heads=2", "--ppo-set", "ffn_dim=8", "--ppo-set", "head_hidden=8"]
    main([*args, "--run-dir", str(tmp_path / "whole")])
    main([*args, "--run-dir", str(tmp_path / "here"), "--stop-after", "1"])
    shutil.copytree(tmp_path / "here", tmp_path / "moved")
    saved = json.load(open(tmp_path / "moved" / "config.json"))
    assert saved["slate_run_dir"].endswith(os.path.join("pretrained", "slate",
                                                        "Navigation5x5-quick"))
    saved["slate_run_dir"] = "/another/machine/pretrained/slate/Navigation5x5-quick"
    json.dump(saved, open(tmp_path / "moved" / "config.json", "w"))
    capsys.readouterr()
    main([*args, "--run-dir", str(tmp_path / "moved"), "--resume"])
    assert "the run's SLATE folder '/another/machine/pretrained/slate/Navigation5x5-quick' " \
        "is not on this machine: using" in capsys.readouterr().out

    def rows(name):
        return [json.loads(line) for line in open(tmp_path / name / "metrics.jsonl")]

    whole, moved = rows("whole"), rows("moved")
    assert [r["env_steps"] for r in moved] == [16, 32]
    assert moved == whole


def test_ocrl_rollout_defaults_and_saved_runs_keep_theirs():
    """A fresh run takes the authors' 4 x 2,048 rollout; a saved run is rebuilt from the
    fields it resolved, whatever the defaults are now (num_updates comes from its config);
    a run saved with its overrides alone falls back to them over today's defaults."""
    from roca_jax import ocrl_cli

    config = make_config("navigation3x3", "quick", algo="ocrl", obs_mode="state",
                         total_steps=20_000, eval_every=10_000)
    fresh = ocrl_cli.make_ppo_config(config, {})
    assert (fresh.num_envs, fresh.num_steps, fresh.num_updates) == (4, 2048, 3)
    saved = {"ppo_config": {"update_epochs": 2},
             "ppo_config_resolved": {**{f: getattr(fresh, f) for f in (
                 "update_epochs", "minibatch_size", "ent_coef")}, "num_envs": 8,
                 "num_steps": 128, "num_updates": 99}}
    old = ocrl_cli.make_ppo_config(config, ocrl_cli.saved_ppo_fields(saved))
    # 9 iterations of 8 x 128 between evaluations (9,216 steps), three to cover 20k steps.
    assert (old.num_envs, old.num_steps, old.num_updates) == (8, 128, 27)
    legacy = ocrl_cli.make_ppo_config(config, ocrl_cli.saved_ppo_fields(
        {"ppo_config": {"num_steps": 1024}}))
    assert (legacy.num_envs, legacy.num_steps, legacy.update_epochs) == (4, 1024, 10)


def test_roca_cswm_has_the_papers_cswm_slot_count():
    """The paper's appendix "ROCA-CSWM": num_slots 5 / 8 / 6, the slot size SLATE's."""
    for task, slots, slot_size in [("navigation5x5", 5, 64), ("pushingnoagent5x5", 5, 64),
                                   ("navigation10x10", 8, 64), ("object_reaching", 6, 192)]:
        config = make_config(task, "paper", algo="roca_cswm")
        assert (config.num_slots, config.slot_size, config.batch_size) == (
            slots, slot_size, 256), task
        assert make_config(task, "paper").num_slots != slots  # ROCA's SLATE has its own
    config = make_config("navigation5x5", "paper", algo="roca_cswm")
    trainer = make_train(config.replace(**{**TINY, "batch_size": 4}))
    assert (trainer.pixel_encoder.num_slots, trainer.num_slots) == (5, 5)


def test_roca_no_tuning_is_refused_for_continuous_actions():
    with pytest.raises(ValueError, match="roca_no_tuning' sets the discrete target entropy"):
        make_train(make_config("object_reaching", "quick", algo="roca_no_tuning",
                               obs_mode="state"))
