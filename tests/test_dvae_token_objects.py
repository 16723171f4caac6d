"""experiments.dvae_token_objects: patch labels, token-object counts and their mutual
information by hand, and a run on the tiny test SLATE."""

import numpy as np
import pytest

from experiments import dvae_token_objects as dt


def test_patch_labels_by_hand():
    # One 8x8 mask at resolution 8: four 4x4 patches. Top left all background; top right
    # 12 of 16 pixels object 2; bottom left half object 1 and half object 3 (ties go to the
    # lower id); bottom right all object 1.
    mask = np.zeros((1, 8, 8), np.int32)
    mask[0, 0:3, 4:8] = 2
    mask[0, 4:8, 0:2] = 1
    mask[0, 4:8, 2:4] = 3
    mask[0, 4:8, 4:8] = 1
    major, share = dt.patch_labels(mask, 8)
    np.testing.assert_array_equal(major[0], [[0, 2], [1, 1]])
    np.testing.assert_allclose(share[0], [[1.0, 0.75], [0.5, 1.0]])
    # A 4x4 mask taken to resolution 8 by nearest neighbour: each pixel becomes 2x2.
    small = np.array([[[0, 0, 1, 1], [0, 0, 1, 1], [2, 2, 0, 0], [2, 2, 0, 0]]])
    major, share = dt.patch_labels(small, 8)
    np.testing.assert_array_equal(major[0], [[0, 1], [2, 0]])
    with pytest.raises(ValueError, match="resolution=6 a multiple of patch=4"):
        dt.patch_labels(mask, 6)


def test_mutual_information_by_hand():
    # A token that names the object: I = H(object) = log 2 for two equally common objects.
    named = dt.token_object_table(np.eye(3)[[1, 1, 2, 2]], np.array([1, 1, 2, 2]))
    assert named.shape == (3, 3)
    mi, h = dt.mutual_information(named)
    assert mi == pytest.approx(np.log(2)) and h == pytest.approx(np.log(2))
    # One token for both objects: nothing.
    mi, h = dt.mutual_information(dt.token_object_table(np.eye(3)[[0, 0, 0, 0]],
                                                        np.array([1, 1, 2, 2])))
    assert mi == pytest.approx(0.0, abs=1e-12) and h == pytest.approx(np.log(2))
    # Soft rows: object 1's patches put 3/4 on token 0, object 2's 1/4: the joint is
    # [[3/8, 1/8], [1/8, 3/8]], I = log 2 - H(3/4, 1/4).
    soft = np.array([[0.75, 0.25], [0.25, 0.75]])
    table = dt.token_object_table(soft, np.array([1, 2]))
    np.testing.assert_allclose(table[:, 1:], [[0.75, 0.25], [0.25, 0.75]])
    h_q = -(0.75 * np.log(0.75) + 0.25 * np.log(0.25))
    assert dt.mutual_information(table)[0] == pytest.approx(np.log(2) - h_q)
    with pytest.raises(ValueError, match="expected \\[M, V\\] and \\[M\\]"):
        dt.token_object_table(np.ones((3, 2)), np.array([1, 2]))
    with pytest.raises(ValueError, match="empty"):
        dt.mutual_information(np.zeros((2, 2)))


def test_pairs_sharing_a_slot_by_hand():
    # One 3x4 frame: objects 1 and 2 touch (columns 0 and 1), object 3 is apart (column 3).
    # Slots: 1 and 2 mostly on slot 0 (object 2 has one pixel on slot 1), 3 on slot 0 too.
    ids = np.array([[[1, 2, 0, 3], [1, 2, 0, 3], [1, 2, 0, 3]]])
    labels = np.array([[[0, 0, 5, 0], [0, 1, 5, 0], [0, 0, 5, 0]]])
    tokens = {1: 7, 2: 7, 3: 9}
    got = dt.pairs_sharing_a_slot(labels, ids, tokens, num_slots=6)
    assert got == {"touching, same token": {"pairs": 1, "share": 1.0},
                   "apart, different token": {"pairs": 2, "share": 1.0}}
    # Object 3 on its own slot: the apart pairs no longer share one.
    labels[0, :, 3] = 4
    got = dt.pairs_sharing_a_slot(labels, ids, tokens, num_slots=6)
    assert got["apart, different token"] == {"pairs": 2, "share": 0.0}
    assert got["touching, same token"] == {"pairs": 1, "share": 1.0}
    with pytest.raises(ValueError, match="must both be \\[N, H, W\\]"):
        dt.pairs_sharing_a_slot(labels[0], ids[0], tokens, 6)


def test_main_on_the_tiny_test_slate(tmp_path):
    result = dt.main(["--run-dirs", "tests/data/slate_navigation5x5_quick_v1", "--frames", "8",
                      "--data-root", str(tmp_path / "data"), "--out", str(tmp_path / "o.json")])
    (row,) = result["rows"]
    assert row["frames"] == 8 and row["vocab_size"] == 32
    assert 1 <= row["tokens_used"]["foreground"] <= 32
    for name in ("argmax", "sampled"):
        assert 0.0 <= row[name]["share_of_object_entropy"] <= 1.0
    assert sum(o["patches"] for o in row["per_object"].values()) == row["foreground_patches"]
    assert set(row["object_token"]) == set(row["per_object"])
    assert set(row["colour_from_argmax_tokens"]) == set(row["per_object"])
    for colour in row["colour_from_argmax_tokens"].values():
        assert all(0.0 <= c <= 255.0 for c in colour["frames"] + colour["decoded"])
    assert sum(g["pairs"] for g in row["pairs_sharing_a_slot"].values()) > 0
    assert (tmp_path / "o.json").exists()
