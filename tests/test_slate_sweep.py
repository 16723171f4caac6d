"""SLATE pre-training sweeps: ``--seeds`` and ``--sweep`` run every member in one compiled
program; each member is a complete run folder, and the member with the base config's numbers
and seed follows the single run."""

import json
import os

import numpy as np
import pytest
import slate_support

from roca_jax.pretrain import main
from roca_jax.slate import SlateEncoder

SWEEP = ["--seeds", "2", "--sweep", "lr_encoder=0.001,0.0005"]  # TINY's lr_encoder is 0.001


def rows(path):
    with open(path / "metrics.jsonl") as f:
        return [json.loads(line) for line in f]


def run(tmp, name, *extra):
    return main([*slate_support.cli_args(), "--run-dir", str(tmp / name), "--data-root",
                 str(tmp / "data"), *extra])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("slate-sweep")
    single = run(tmp, "single")
    sweep = run(tmp, "sweep", *SWEEP)
    first = run(tmp, "split", *SWEEP, "--stop-after", "4")
    resumed = main(["--resume", "--run-dir", str(tmp / "split"), "--data-root",
                    str(tmp / "data")])
    run(tmp, "mapped", *SWEEP, "--members-by", "map")
    return tmp, single, sweep, first, resumed


def test_every_grid_point_runs_with_every_seed(runs):
    tmp, _, sweep, _, _ = runs
    members = [(m["point"], m["seed"]) for m in sweep["members"]]
    assert members == [({"lr_encoder": 0.001}, 0), ({"lr_encoder": 0.001}, 1),
                       ({"lr_encoder": 0.0005}, 0), ({"lr_encoder": 0.0005}, 1)]
    assert sorted(os.listdir(tmp / "sweep" / "members")) == ["m0", "m1", "m2", "m3"]
    r = rows(tmp / "sweep")
    assert sorted({(x["kind"], x["step"], x["member"]) for x in r}) == sorted(
        (kind, step, m) for kind in ("train", "val") for step in (4, 8) for m in range(4))
    saved = json.load(open(tmp / "sweep" / "members" / "m2" / "config.json"))
    assert saved["config"]["lr_encoder"] == 0.0005 and saved["config"]["seed"] == 0
    assert saved["sweep_member"]["point"] == {"lr_encoder": 0.0005}
    best = max(sweep["members"], key=lambda m: m["fg_ari"])
    assert sweep["best"] == best


def test_the_base_member_follows_the_single_run(runs):
    tmp, single, _, _, _ = runs
    base = rows(tmp / "sweep" / "members" / "m0")
    alone = rows(tmp / "single")
    assert [(x["kind"], x["step"]) for x in base] == [(x["kind"], x["step"]) for x in alone]
    for x, y in zip(base, alone, strict=True):
        for name in ("loss", "dvae_mse", "cross_entropy", "fg_ari"):
            if name in y:  # vmapped convolutions may round differently
                np.testing.assert_allclose(x[name], y[name], rtol=1e-3, atol=1e-3)


def test_members_stepped_one_after_another_follow_the_batched_ones(runs):
    tmp = runs[0]
    assert json.load(open(tmp / "mapped" / "config.json"))["members_by"] == "map"
    assert json.load(open(tmp / "sweep" / "config.json"))["members_by"] == "vmap"
    mapped, batched = rows(tmp / "mapped"), rows(tmp / "sweep")
    assert [(x["kind"], x["step"], x["member"]) for x in mapped] == [
        (x["kind"], x["step"], x["member"]) for x in batched]
    for x, y in zip(mapped, batched, strict=True):
        for name in ("loss", "dvae_mse", "cross_entropy", "fg_ari"):
            if name in y:
                np.testing.assert_allclose(x[name], y[name], rtol=1e-3, atol=1e-3)
    # lax.map runs each member's own step: member 0 is the single run's
    alone = [x for x in rows(tmp / "single") if x["kind"] == "train"]
    first = [x for x in mapped if x["kind"] == "train" and x["member"] == 0]
    np.testing.assert_allclose([x["loss"] for x in first], [x["loss"] for x in alone],
                               rtol=1e-4)


def test_seeds_and_grid_points_give_different_runs(runs):
    tmp = runs[0]
    losses = {m: [x["loss"] for x in rows(tmp / "sweep" / "members" / f"m{m}")
                  if x["kind"] == "train"] for m in range(4)}
    assert losses[0][0] != losses[1][0]  # another seed: another initialisation
    assert losses[0][0] != losses[2][0]  # another encoder learning rate
    assert len({round(v[-1], 3) for v in losses.values()}) == 4


def test_a_member_folder_is_a_slate_run(runs):
    tmp = runs[0]
    folder = tmp / "sweep" / "members" / "m3"
    assert {"config.json", "metrics.jsonl", "params", "summary.json", "curves.png"} <= set(
        os.listdir(folder))
    encoder = SlateEncoder.from_run_dir(str(folder))
    assert encoder.config.lr_encoder == 0.0005 and encoder.config.seed == 1
    frames = slate_support.rollout()["frames"][:4]
    assert encoder(frames, None, np.zeros((4, 3, 8), np.float32)).shape == (4, 3, 8)


def test_a_resumed_sweep_gives_the_same_numbers(runs):
    tmp, _, sweep, first, resumed = runs
    assert first["stopped_at"] == 4 and "stopped_at" not in resumed
    strip = lambda r: [{k: v for k, v in x.items() if k != "steps_per_s"} for x in r]
    assert strip(rows(tmp / "split")) == strip(rows(tmp / "sweep"))
    assert [{**m, "run_dir": os.path.basename(m["run_dir"])} for m in resumed["members"]] == [
        {**m, "run_dir": os.path.basename(m["run_dir"])} for m in sweep["members"]]


def test_only_numeric_fields_can_be_swept(runs, capsys):
    tmp = runs[0]
    with pytest.raises(SystemExit) as err:
        run(tmp, "bad", "--sweep", "resolution=16,32")
    assert err.value.code == 2
    assert "resolution fixes shapes or loop lengths" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        run(tmp, "bad", "--seeds", "0")
    assert "--seeds=0 must be at least 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        run(tmp, "bad", *SWEEP, "--members-by", "pmap")
    err = capsys.readouterr().err  # choices are quoted from Python 3.12 on
    assert "--members-by: invalid choice: 'pmap'" in err
    assert "vmap" in err.replace("--members-by", "")
