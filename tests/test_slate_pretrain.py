"""The SLATE pre-training command line at tiny sizes: run folder, resume equals an
uninterrupted run, finding checkpoints by task name, the encoder interface, and errors."""

import json
import os
import shutil

import jax
import numpy as np
import pytest
import slate_support

from roca_jax.cli import host_cpu
from roca_jax.pretrain import (
    Pretrainer,
    batch_indices,
    checkpoint_candidates,
    default_run_dir,
    evaluate,
    find_checkpoint,
    load_params,
    main,
    val_envs,
)
from roca_jax.slate import SlateEncoder, make_slate_config
from roca_jax.slate_data import load_or_collect


def run(tmp, name, *extra):
    return main([*slate_support.cli_args(), "--run-dir", str(tmp / name), "--data-root",
                 str(tmp / "data"), *extra])


def rows(path):
    with open(path / "metrics.jsonl") as f:
        return [json.loads(line) for line in f]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("slate-runs")
    full = run(tmp, "full")
    first = run(tmp, "split", "--stop-after", "4")
    resumed = main(["--resume", "--run-dir", str(tmp / "split"), "--data-root",
                    str(tmp / "data")])
    return tmp, full, first, resumed


def test_the_config_is_the_shared_tiny_one():
    assert make_slate_config(slate_support.TASK, "quick", **slate_support.TINY) == (
        slate_support.config())


def test_a_run_leaves_config_metrics_checkpoints_params_and_curves(runs):
    tmp, full, _, _ = runs
    path = tmp / "full"
    assert sorted(os.listdir(path)) == ["checkpoints", "config.json", "curves.png",
                                        "metrics.jsonl", "params", "summary.json"]
    saved = json.load(open(path / "config.json"))
    assert saved["config"]["task"] == "Navigation3x3" and saved["preset"] == "quick"
    assert saved["host_cpu"] == host_cpu()
    assert saved["data"]["train"] == 256 and saved["data"]["val"] == 64
    r = rows(path)
    assert [(x["kind"], x["step"]) for x in r] == [("train", 4), ("val", 4), ("train", 8),
                                                  ("val", 8)]
    for x in r:
        if x["kind"] == "val":
            assert -1.0 <= x["fg_ari"] <= 1.0 and 0.0 <= x["slot_stability"] <= 1.0
            assert x["dvae_mse"] > 0 and x["cross_entropy"] > 0
            assert x["cross_entropy_other_slots"] > 0
            assert 0.0 <= x["slot_stability_random"] <= 1.0
        else:
            assert x["steps_per_s"] > 0 and np.isfinite(x["loss"])
    assert sorted(os.listdir(path / "checkpoints")) == ["4", "8"]
    assert full["step"] == 8 and full["val_fg_ari"] == r[-1]["fg_ari"]
    summary = json.load(open(path / "summary.json"))
    assert summary["total_steps"] == 8 and summary["steps_per_s"] > 0
    # The data were collected once into the data root and reused by the later runs.
    assert sorted(os.listdir(tmp / "data" / "Navigation3x3")) == ["train-n256-s0",
                                                                  "val-n64-s0"]


def test_resume_continues_with_the_same_numbers(runs):
    tmp, full, first, resumed = runs
    assert first["stopped_at"] == 4 and "stopped_at" not in resumed
    assert rows(tmp / "split") == [
        {**x, "steps_per_s": y["steps_per_s"]} if x["kind"] == "train" else x
        for x, y in zip(rows(tmp / "full"), rows(tmp / "split"), strict=True)]
    _, a = load_params(str(tmp / "full"))
    _, b = load_params(str(tmp / "split"))
    jax.tree.map(np.testing.assert_array_equal, a, b)


def test_a_finished_run_carries_on_with_more_steps(runs, capsys):
    tmp, full = runs[0], runs[1]
    short = run(tmp, "short", "--steps", "4")
    assert short["step"] == 4 and short["total_steps"] == 4
    again = main(["--resume", "--run-dir", str(tmp / "short"), "--data-root",
                  str(tmp / "data")])
    assert again == short  # finished: nothing is trained and the summary stays
    assert "finished at step 4 of 4; nothing to do" in capsys.readouterr().out
    longer = main(["--resume", "--run-dir", str(tmp / "short"), "--steps", "8",
                   "--data-root", str(tmp / "data")])
    assert longer["step"] == 8 and longer["val_fg_ari"] == full["val_fg_ari"]
    strip = lambda r: [{k: v for k, v in x.items() if k != "steps_per_s"} for x in r]
    assert strip(rows(tmp / "short")) == strip(rows(tmp / "full"))
    saved = json.load(open(tmp / "short" / "config.json"))
    assert saved["config"]["steps"] == 8 and saved["resumed_with"] == [{"steps": 8}]
    with pytest.raises(SystemExit):
        main(["--resume", "--run-dir", str(tmp / "short"), "--set", "lr_encoder=0.5",
              "--data-root", str(tmp / "data")])
    assert "['lr_encoder'] cannot change in a resumed run (only steps, epochs" in (
        capsys.readouterr().err)
    # The original command line repeated with --resume: its settings are no change.
    lr = saved["config"]["lr_encoder"]
    same = main(["--resume", "--run-dir", str(tmp / "short"), "--set", f"lr_encoder={lr}",
                 "--steps", "8", "--data-root", str(tmp / "data")])
    assert same == longer and "nothing to do" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["--resume", "--run-dir", str(tmp / "short"), "--steps", "4",
              "--data-root", str(tmp / "data")])
    assert "--steps 4 is below step 8, which the run in" in capsys.readouterr().err


def test_a_time_limit_stops_after_the_chunk_with_a_checkpoint(runs, capsys):
    tmp = runs[0]
    out = run(tmp, "timed", "--time-limit", "1e-6")  # passed before the first chunk ends
    assert out["stopped_at"] == 4
    assert sorted(os.listdir(tmp / "timed" / "checkpoints")) == ["4"]
    assert "continue with --resume --run-dir" in capsys.readouterr().out
    strip = lambda r: [{k: v for k, v in x.items() if k != "steps_per_s"} for x in r]
    assert strip(rows(tmp / "timed")) == strip(rows(tmp / "full"))[:2]
    with pytest.raises(SystemExit):
        run(tmp, "timed2", "--time-limit", "0")
    assert "--time-limit=0.0 must be positive" in capsys.readouterr().err
    assert not os.path.exists(tmp / "timed2")  # refused before anything was written


def test_batches_are_epoch_permutations_fixed_by_the_step():
    config = slate_support.config()  # batch 8
    idx = batch_indices(config, 0, 32, 256)  # 32 steps = one epoch of 256 frames
    assert idx.shape == (32, 8)
    assert sorted(idx.reshape(-1).tolist()) == list(range(256))
    np.testing.assert_array_equal(batch_indices(config, 5, 3, 256), idx[5:8])
    nxt = batch_indices(config, 32, 32, 256)
    assert sorted(nxt.reshape(-1).tolist()) == list(range(256))
    assert not np.array_equal(nxt, idx)
    with pytest.raises(ValueError, match="batch_size=8 exceeds the 4 training frames"):
        batch_indices(config, 0, 1, 4)


def test_find_checkpoint_by_task_name(runs, tmp_path, monkeypatch):
    tmp = runs[0]
    monkeypatch.chdir(tmp_path)
    # Keep a real checkpoint of the repository out of this test.
    monkeypatch.setattr("roca_jax.pretrain.REPO_ROOT", str(tmp_path / "repo"))
    with pytest.raises(FileNotFoundError) as err:
        find_checkpoint("navigation3x3")
    message = str(err.value)
    places = checkpoint_candidates("navigation3x3")
    assert len(places) == 4 and all(place in message for place in places)
    assert os.path.join(str(tmp_path), "pretrained", "slate", "Navigation3x3") in message
    target = tmp_path / "checkpoints" / "slate" / "Navigation3x3"
    target.parent.mkdir(parents=True)
    os.symlink(tmp / "full", target)
    assert find_checkpoint("NAVIGATION_3x3") == str(target)
    # A committed checkpoint under pretrained/ wins over a local training run.
    committed = tmp_path / "pretrained" / "slate" / "Navigation3x3"
    committed.parent.mkdir(parents=True)
    os.symlink(tmp / "split", committed)
    assert find_checkpoint("navigation3x3") == str(committed)
    with pytest.raises(ValueError, match="unknown task 'navigation4x4'"):
        find_checkpoint("navigation4x4")


def test_a_preset_finds_only_its_own_finished_run(runs, tmp_path, monkeypatch):
    tmp = runs[0]
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("roca_jax.pretrain.REPO_ROOT", str(tmp_path / "repo"))
    assert default_run_dir("navigation_3x3", "quick") == os.path.join(
        "checkpoints", "slate", "Navigation3x3-quick")
    assert default_run_dir("navigation3x3", "paper") == os.path.join(
        "checkpoints", "slate", "Navigation3x3")
    quick = tmp_path / "checkpoints" / "slate" / "Navigation3x3-quick"
    quick.parent.mkdir(parents=True)
    os.symlink(tmp / "full", quick)
    assert find_checkpoint("navigation3x3", "quick") == str(quick)
    # The tiny runs are of the quick preset: under the paper's folder name they are passed
    # over when the paper preset is asked for (and found when no preset is named).
    os.symlink(tmp / "full", tmp_path / "checkpoints" / "slate" / "Navigation3x3")
    with pytest.raises(FileNotFoundError, match="of the 'paper' preset"):
        find_checkpoint("navigation3x3", "paper")
    assert find_checkpoint("navigation3x3") == str(tmp_path / "checkpoints" / "slate"
                                                    / "Navigation3x3")
    # An interrupted pre-training (parameters saved, no summary.json) is not used.
    unfinished = tmp_path / "pretrained" / "slate" / "Navigation3x3-quick"
    shutil.copytree(tmp / "full", unfinished)
    os.remove(unfinished / "summary.json")
    assert find_checkpoint("navigation3x3", "quick") == str(quick)


def test_the_encoder_loads_from_a_run_folder(runs):
    tmp = runs[0]
    encoder = SlateEncoder.from_run_dir(str(tmp / "full"))
    assert (encoder.num_slots, encoder.slot_dim) == (3, 8)
    assert encoder.config == slate_support.config()
    frames = slate_support.rollout()["frames"][:6]  # the shapes test_slate_modules compiles
    slots = encoder(frames, jax.random.key(0))
    assert slots.shape == (6, 3, 8)
    again, maps = encoder.with_attention(frames, jax.random.key(0), slots)
    assert again.shape == (6, 3, 8) and maps.shape == (6, 3, 16, 16)


def _fails(capsys, argv, message):
    with pytest.raises(SystemExit) as err:
        main(argv)
    assert err.value.code == 2
    assert message in capsys.readouterr().err


def test_bad_arguments_exit_2_with_a_clear_message(runs, capsys, tmp_path):
    tmp = runs[0]
    data = ["--data-root", str(tmp / "data")]
    _fails(capsys, ["--task", "mars", *data], "unknown task 'mars'; known tasks:")
    _fails(capsys, ["--task", "navigation3x3", "--preset", "huge", *data],
           "unknown preset 'huge'; known presets: paper, quick")
    _fails(capsys, ["--task", "navigation3x3", "--set", "slotz=3", *data],
           "unknown SLATE config fields ['slotz']")
    _fails(capsys, ["--task", "navigation3x3", "--set", "resolution=30", *data],
           "resolution=30 must be a multiple of 4")
    _fails(capsys, ["--task", "navigation3x3", "--set", "oops", *data],
           "--set 'oops': expected FIELD=VALUE")
    _fails(capsys, ["--resume", "--run-dir", str(tmp_path / "none"), *data],
           "--resume needs a run folder holding config.json")
    _fails(capsys, [*slate_support.cli_args(), "--run-dir", str(tmp / "full"), *data],
           "already holds a run; pass --resume to continue it")


def test_a_corrupt_checkpoint_exits_2(runs, capsys, tmp_path):
    tmp = runs[0]
    broken = tmp_path / "broken"
    os.makedirs(broken)
    for name in ("config.json", "metrics.jsonl"):
        (broken / name).write_bytes((tmp / "full" / name).read_bytes())
    step_dir = broken / "checkpoints" / "8"
    os.makedirs(step_dir)
    (step_dir / "garbage").write_text("not a checkpoint")
    _fails(capsys, ["--resume", "--run-dir", str(broken), "--data-root", str(tmp / "data")],
           "cannot be read")


def test_attention_map_figure_from_a_checkpoint(runs, tmp_path):
    from experiments.slate_attention_maps import main as figure

    tmp = runs[0]
    out = tmp_path / "maps.png"
    result = figure(["--run-dir", str(tmp / "full"), "--frames", "2", "--data-root",
                     str(tmp / "data"), "--out", str(out)])
    assert out.stat().st_size > 1000 and result["slots"] == (2, 3, 8)
    assert all(-1.0 <= s <= 1.0 for s in result["fg_ari"])


def test_slot_stability_by_pre_initialised_iterations(runs, tmp_path, capsys):
    from experiments.preinit_iterations import main as by_iterations

    tmp = runs[0]
    result = by_iterations(["--run-dir", str(tmp / "full"), "--iterations", "1", "2",
                            "--data-root", str(tmp / "data"), "--out",
                            str(tmp_path / "r.json")])
    r1, r2 = result["rows"]
    assert (r1["preinit_iterations"], r2["preinit_iterations"]) == (1, 2)
    assert r1["fg_ari"] == r2["fg_ari"]  # frame t is encoded from a random start either way
    assert r1["slot_stability_random"] == r2["slot_stability_random"]
    assert r1["slot_stability"] != r2["slot_stability"]
    assert all(0.0 <= r[k] <= 1.0 for r in (r1, r2)
               for k in ("slot_stability", "slot_stability_random"))
    # the tiny model trains with 2 iterations: a count of 2 is the default evaluation
    default = json.load(open(tmp / "full" / "summary.json"))["val_slot_stability"]
    assert r2["slot_stability"] == pytest.approx(default, abs=1e-6)
    with pytest.raises(SystemExit):
        by_iterations(["--run-dir", str(tmp / "full"), "--iterations", "0"])
    assert "--iterations [0]: each count must be at least 1" in capsys.readouterr().err


def test_evaluate_slate_reports_the_run_s_own_held_out_metrics(runs, tmp_path, capsys):
    from experiments.evaluate_slate import main as evaluate_slate

    tmp = runs[0]
    result = evaluate_slate(["--run-dirs", str(tmp / "full"), "--data-root",
                             str(tmp / "data"), "--out", str(tmp_path / "e.json")])
    (row,) = result["rows"]
    summary = json.load(open(tmp / "full" / "summary.json"))
    assert row["fg_ari"] == pytest.approx(summary["val_fg_ari"], abs=1e-6)
    assert row["slot_stability"] == pytest.approx(summary["val_slot_stability"], abs=1e-6)
    assert -1.0 <= row["ocrl_ari"] <= 1.0 and row["val_frames"] > 0
    assert json.load(open(tmp_path / "e.json"))["rows"][0]["ocrl_ari"] == row["ocrl_ari"]
    # the metrics cover the frames that have a next frame, fewer than the held-out frames
    scored = sum(b["frames"] for b in row["fg_ari_by_touching"].values())
    assert 0 < scored < row["val_frames"]
    assert (f"over the {scored} of {row['val_frames']} held-out frames that have a next frame"
            in capsys.readouterr().out)


def test_evaluate_slate_set_changes_how_the_parameters_run(runs, tmp_path, capsys):
    """``--set conv_dtype=bfloat16`` runs the same parameters with bfloat16 convolutions: the
    reconstruction error moves a little, not much. ``num_iterations`` and ``num_slots`` run
    the same parameters for more slot-attention rounds or with more slots (their shapes do
    not depend on either); a field that would change the parameters is refused by name
    before anything loads."""
    from experiments.evaluate_slate import main as evaluate_slate

    tmp = runs[0]
    args = ["--run-dirs", str(tmp / "full"), "--data-root", str(tmp / "data")]
    (f32,) = evaluate_slate(args)["rows"]
    (bf16,) = evaluate_slate(args + ["--set", "conv_dtype=bfloat16"])["rows"]
    assert bf16["overrides"] == {"conv_dtype": "bfloat16"} and f32["overrides"] == {}
    assert bf16["dvae_mse"] != f32["dvae_mse"]
    assert bf16["dvae_mse"] == pytest.approx(f32["dvae_mse"], rel=0.05)
    assert bf16["val_frames"] == f32["val_frames"]
    (more,) = evaluate_slate(args + ["--set", "num_iterations=4", "--set", "num_slots=5"])["rows"]
    assert more["overrides"] == {"num_iterations": 4, "num_slots": 5}
    # the decoder reads five slots after four rounds: another cross-entropy, same dVAE
    assert more["cross_entropy"] != f32["cross_entropy"]
    assert more["dvae_mse"] == f32["dvae_mse"]
    capsys.readouterr()
    with pytest.raises(SystemExit):
        evaluate_slate(args + ["--set", "slot_size=8"])
    assert ("--set slot_size: evaluation may change only conv_dtype, preinit_iterations, "
            "num_iterations, num_slots, val_frames, eval_batch") in capsys.readouterr().err


def test_export_writes_float16_parameters_that_load_as_float32(runs, tmp_path, capsys):
    from experiments.export_slate import main as export_slate

    tmp = runs[0]
    dest = tmp_path / "exported"
    result = export_slate(["--run-dir", str(tmp / "full"), "--to", str(dest), "--data-root",
                           str(tmp / "data")])
    assert sorted(os.listdir(dest)) == ["config.json", "curves.png", "export.json",
                                        "metrics.jsonl", "params", "summary.json"]
    _, original = load_params(str(tmp / "full"))
    config, exported = load_params(str(dest))
    assert config == load_params(str(tmp / "full"))[0]
    for a, b in zip(jax.tree.leaves(original), jax.tree.leaves(exported), strict=True):
        assert b.dtype == np.float32
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-3, atol=1e-4)
    assert not all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(original),
                                                        jax.tree.leaves(exported), strict=True))
    assert result["exported"]["fg_ari"] == pytest.approx(result["original"]["fg_ari"], abs=0.05)
    assert json.load(open(dest / "export.json"))["dtype"] == "float16"
    with pytest.raises(SystemExit):
        export_slate(["--run-dir", str(tmp / "full"), "--to", str(dest), "--no-evaluate"])
    assert "exists; pass --overwrite to replace it" in capsys.readouterr().err
    val_frames = result["eval_frames"]
    assert val_frames > 8
    again = export_slate(["--run-dir", str(tmp / "full"), "--to", str(dest), "--data-root",
                          str(tmp / "data"), "--overwrite", "--eval-frames", "8"])
    assert again["eval_frames"] == json.load(open(dest / "export.json"))["eval_frames"] == 8
    with pytest.raises(SystemExit):
        export_slate(["--run-dir", str(tmp / "full"), "--to", str(dest), "--eval-frames", "1"])
    assert "--eval-frames=1 must be at least 2" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        export_slate(["--run-dir", str(tmp_path), "--to", str(tmp_path / "x")])
    assert "is not a finished SLATE run (no config.json)" in capsys.readouterr().err


def test_the_committed_gpu_checkpoint_loads_on_this_machine():
    """``pretrained/slate/Navigation5x5`` was written by orbax on a GPU (its metadata names
    ``cuda:0``); it must restore onto whatever device runs the tests and be found by name."""
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    committed = os.path.join(repo, "pretrained", "slate", "Navigation5x5")
    assert find_checkpoint("navigation_5x5") == committed
    config, params = load_params(committed)
    assert (config.task, config.num_slots, config.slot_size, config.resolution) == (
        "Navigation5x5", 6, 64, 64)
    leaves = jax.tree.leaves(params)
    assert all(leaf.devices() == {jax.devices()[0]} for leaf in leaves)
    with open(os.path.join(committed, "summary.json")) as f:
        summary = json.load(f)
    assert summary["step"] == 20_000 and summary["device"].startswith("NVIDIA")
    encoder = SlateEncoder.from_task("Navigation5x5")
    frames = np.zeros((2, 50, 50, 3), np.uint8)
    slots = encoder(frames, jax.random.key(0))
    assert slots.shape == (2, 6, 64) and bool(np.all(np.isfinite(np.asarray(slots))))


def test_the_committed_object_reaching_slates_serve_their_presets():
    """``ObjectReaching-quick`` (CPU) serves the quick preset only; ``ObjectReaching`` (paper
    sizes, trained on a GPU, stored in float16) the paper's, restored as float32."""
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    quick = os.path.join(repo, "pretrained", "slate", "ObjectReaching-quick")
    paper = os.path.join(repo, "pretrained", "slate", "ObjectReaching")
    assert find_checkpoint("object_reaching", "quick") == quick
    assert find_checkpoint("object_reaching", "paper") == paper
    for preset, sizes in (("quick", (10, 32, 32)), ("paper", (10, 192, 64))):
        encoder = SlateEncoder.from_task("object_reaching", preset)
        c = encoder.config
        assert (c.num_slots, c.slot_size, c.resolution) == sizes, preset
        slots = encoder(np.zeros((2, 64, 64, 3), np.uint8), jax.random.key(0))
        assert slots.shape == (2, *sizes[:2]) and bool(np.all(np.isfinite(np.asarray(slots))))
    _, params = load_params(paper)
    assert {leaf.dtype for leaf in jax.tree.leaves(params)} == {np.dtype(np.float32)}
    with open(os.path.join(paper, "export.json")) as f:
        export = json.load(f)
    assert export["dtype"] == "float16" and export["params_bytes"] < 20e6


def _recorded_metrics_hold(folder, tmp_path, step):
    """Evaluate the SLATE in ``folder`` on its own held-out frames (collected into
    ``tmp_path``), check the numbers its ``summary.json`` recorded, and return the metrics
    with the frames' object-id masks."""
    config, params = load_params(folder)
    val = load_or_collect(config.task, config.val_frames, config.seed, "val", str(tmp_path),
                          val_envs(config), verbose=False)
    got = evaluate(Pretrainer(config), params, val, step, by_touching=True)
    with open(os.path.join(folder, "summary.json")) as f:
        recorded = json.load(f)
    for name in ("dvae_mse", "cross_entropy", "cross_entropy_other_slots", "fg_ari"):
        np.testing.assert_allclose(got[name], recorded[f"val_{name}"], rtol=1e-4)
    return config, got, np.asarray(val.masks)[val.consecutive_pairs()]


def test_a_slate_saved_before_the_ocrl_layers_still_computes_what_it_recorded(tmp_path):
    """``tests/data/slate_navigation5x5_quick_v1`` (the committed quick SLATE until
    2026-12-21) predates the OCRL decoder and conv-block defaults: loaded through its own
    config it must still compute what it recorded."""
    here = os.path.dirname(os.path.abspath(__file__))
    config, got, _ = _recorded_metrics_hold(
        os.path.join(here, "data", "slate_navigation5x5_quick_v1"), tmp_path, 1500)
    assert config.decoder_variant == "v1" and config.conv_group_norm
    # its FG-ARI of 0.007 comes from one slot holding nearly every object, whole
    assert got["object_purity"] > 0.95 and got["objects_sharing_a_slot"] > 0.95


def test_the_committed_quick_slate_binds_and_reproduces_its_recorded_metrics(tmp_path):
    """``pretrained/slate/Navigation5x5-quick`` (40k CPU steps) binds most objects, and its
    FG-ARI split by touching object pairs matches pair counts made here pixel by pixel."""
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    committed = os.path.join(repo, "pretrained", "slate", "Navigation5x5-quick")
    config, got, masks = _recorded_metrics_hold(committed, tmp_path, 10**9)
    assert config.steps == 40_000 and config.decoder_variant == "ocrl"
    assert got["fg_ari"] > 0.6 and got["objects_sharing_a_slot"] < 0.5
    assert got["slot_stability"] > got["slot_stability_random"] + 0.4

    def pairs_touching(m):  # distinct object pairs that are horizontal or vertical neighbours
        found = set()
        for a, b in ((m[:, 1:], m[:, :-1]), (m[1:], m[:-1])):
            hit = (a > 0) & (b > 0) & (a != b)
            found |= {(min(x, y), max(x, y)) for x, y in zip(a[hit], b[hit], strict=True)}
        return len(found)
    counts = np.array([pairs_touching(m) for m in masks])
    isolated = counts == 0
    assert 0 < sum(isolated) < len(isolated)
    assert got["frames_isolated"] == pytest.approx(np.mean(isolated))

    # FG-ARI by the number of distinct touching object pairs
    by = got["fg_ari_by_touching"]
    assert {k: b["frames"] for k, b in by.items()} == {
        str(k): int(np.sum(counts == k)) for k in np.unique(counts)}
    assert len(by) >= 3 and by["0"]["fg_ari"] == got["fg_ari_isolated"]
    # this encoder merges touching neighbours: frames with none score best
    assert by["0"]["fg_ari"] > by["2"]["fg_ari"] + 0.1


def test_a_damaged_slate_config_is_named(tmp_path):
    (tmp_path / "config.json").write_bytes(b"\xff\xfe garbage")
    with pytest.raises(ValueError, match=r"config\.json is not valid JSON .*is it damaged"):
        load_params(str(tmp_path))
