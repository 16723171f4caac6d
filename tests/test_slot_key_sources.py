"""experiments.slot_key_sources: its variance shares by hand, and a run on a tiny SLATE."""

import dataclasses

import numpy as np
import pytest

from experiments import slot_key_sources as ks
from roca_jax.pretrain import load_params, load_val_frames


def test_variance_explained_by_hand():
    # One channel, values 0, 1, 2 and 4, 5, 6 in two groups: overall mean 3, total SS
    # 9 + 4 + 1 + 1 + 4 + 9 = 28; group means 1 and 5, within SS 2 + 2 = 4; share 1 - 4/28.
    values = np.array([[0.0], [1.0], [2.0], [4.0], [5.0], [6.0]])
    groups = np.array([7, 7, 7, 9, 9, 9])
    assert ks.variance_explained(values, groups) == pytest.approx(6 / 7)
    # Constant groups explain everything; groups all at the overall mean explain nothing.
    assert ks.variance_explained(np.array([[1.0], [1.0], [3.0]]), np.array([0, 0, 1])) == 1.0
    assert ks.variance_explained(np.array([[0.0], [2.0], [0.0], [2.0]]),
                                 np.array([0, 0, 1, 1])) == pytest.approx(0.0)
    # Channels add: a second channel that is constant within groups lifts the share.
    two = np.concatenate([values, np.array([[0.0], [0.0], [0.0], [2.0], [2.0], [2.0]])], 1)
    # total SS 28 + 6 = 34, within 4 + 0: 1 - 4/34
    assert ks.variance_explained(two, groups) == pytest.approx(1 - 4 / 34)


def test_variance_explained_refuses_bad_input():
    with pytest.raises(ValueError, match="do not vary"):
        ks.variance_explained(np.ones((3, 2)), np.array([0, 1, 2]))
    with pytest.raises(ValueError, match=r"expected \[M, D\] and \[M\]"):
        ks.variance_explained(np.ones((3, 2)), np.array([0, 1]))


def test_cosine_by_distance_separates_same_and_other_objects():
    # 4 x 4 grid, object 1 in the left two columns with key (1, 0), object 2 in the right two
    # with key (0, 1): same-object pairs have cosine 1, other-object pairs 0.
    r = 4
    ids = np.where(np.arange(r * r) % r < 2, 1, 2)[None]
    keys = np.where((ids == 1)[..., None], np.array([1.0, 0.0]), np.array([0.0, 3.0]))
    out = ks.cosine_by_distance(keys, ids, r, pairs=500)
    band = out["1-4"]
    assert band["same_object"] == 1.0 and band["other_object"] == 0.0
    assert band["same_pairs"] > 0 and band["other_pairs"] > 0
    # The largest distance on a 4 x 4 grid is sqrt(18) < 8: the far bands are empty.
    assert out["8-16"]["same_object"] is None and out["8-16"]["same_pairs"] == 0


def test_main_on_the_tiny_test_slate(tmp_path):
    result = ks.main(["--run-dirs", "tests/data/slate_navigation5x5_quick_v1", "--frames", "8",
                      "--random-init", "--data-root", str(tmp_path / "data"),
                      "--out", str(tmp_path / "out.json")])
    rows = result["rows"]
    assert [row["parameters"] for row in rows] == ["trained", "random_init"]
    for row in rows:
        assert row["frames"] == 8
        assert list(row["variance_explained"]) == [name for name, _ in ks.STAGES]
        scores = row["fg_ari_keys_without_position"]
        for arm in ("as_trained", "keys_without_position"):
            assert 0.0 <= scores[arm]["object_purity"] <= 1.0
            assert -1.0 <= scores[arm]["fg_ari"] <= 1.0
        for part in row["variance_explained"].values():
            for share in part.values():
                assert 0.0 <= share["position"] <= 1.0 and 0.0 <= share["object_id"] <= 1.0
    # The two parameter sets compute different keys.
    assert (rows[0]["variance_explained"]["keys"]["foreground"]
            != rows[1]["variance_explained"]["keys"]["foreground"])
    assert (tmp_path / "out.json").exists()


def test_keys_offset_reaches_the_keys(tmp_path):
    config, params = load_params("tests/data/slate_navigation5x5_quick_v1")
    config = dataclasses.replace(config, val_frames=8)
    data = load_val_frames(config, str(tmp_path / "data"), verbose=False)
    frames, masks = data.frames, data.masks
    d, n = config.slot_size, config.resolution ** 2
    plain = ks.keys_offset_fg_ari(config, params, frames, masks, None)
    # A zero offset is the trained encoder, to the last digit.
    assert ks.keys_offset_fg_ari(config, params, frames, masks, np.zeros((n, d))) == plain
    # A large key that grows along the rows makes the attention follow it: the scores change.
    ramp = np.repeat(np.linspace(-50.0, 50.0, config.resolution), config.resolution)
    offset = ramp[:, None] * np.ones((1, d))
    assert ks.keys_offset_fg_ari(config, params, frames, masks, offset) != plain


def test_content_key_encoder_reports_both_streams(tmp_path):
    # slot_keys="content": the keys come from a stream without the position embedding; the
    # report adds that stream's stages, and its CNN stage is the CNN's output before the
    # embedding is added (so the two CNN stages differ, and the content one sees no ramps).
    config, params = load_params("tests/data/slate_navigation5x5_quick_v1")
    config = dataclasses.replace(config, val_frames=8, slot_keys="content")
    data = load_val_frames(config, str(tmp_path / "data"), verbose=False)
    assert [s[0] for s in ks.stages_of(config)] == (
        [name for name, _ in ks.STAGES] + [name for name, *_ in ks.CONTENT_STAGES])
    row = ks.key_sources(config, params, data.frames, data.masks)
    shares = row["variance_explained"]
    assert list(shares) == [s[0] for s in ks.stages_of(config)]
    assert shares["cnn_content"] != shares["cnn_with_position"]
    # The same parameters with the paper's keys: the keys' shares differ from the content ones.
    paper = ks.key_sources(dataclasses.replace(config, slot_keys="position"), params,
                           data.frames, data.masks)
    assert list(paper["variance_explained"]) == [name for name, _ in ks.STAGES]
    assert paper["variance_explained"]["keys"] != shares["keys"]
    assert paper["variance_explained"]["cnn_with_position"] == shares["cnn_with_position"]
