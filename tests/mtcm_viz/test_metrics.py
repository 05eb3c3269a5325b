"""The evaluation protocol on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from mtcm_viz.evaluate import evaluate_scores
from mtcm_viz.inputs import Scores
from mtcm_viz.metrics import (
    absent_rejection,
    accuracy,
    f1,
    frechet_distance,
    mean_std,
    region_pairs,
    roc_auc,
    source_accuracy,
    top1,
)


def test_top1_counts_only_samples_with_a_target():
    liks = [np.array([0.1, 0.9, 0.2]), np.array([0.8, 0.3]), np.array([0.4, 0.6])]
    assert top1(liks, [1, 1, None]) == 0.5


def test_region_pairs_gamma_sampling():
    liks = [np.array([0.9, 0.1, 0.2, 0.3]), np.array([0.7]), np.array([0.2, 0.8])]
    scores, labels = region_pairs(liks, [0, 0, 1], 3, np.random.default_rng(0))
    # the one-candidate image gives no pairs; others: 1 correct + 3 incorrect each
    assert labels.tolist() == [1, 0, 0, 0, 1, 0, 0, 0]
    assert scores[0] == 0.9 and set(scores[1:4]) <= {0.1, 0.2, 0.3}
    assert scores[4] == 0.8 and scores[5:].tolist() == [0.2, 0.2, 0.2]  # j != i, with replacement
    again, _ = region_pairs(liks, [0, 0, 1], 3, np.random.default_rng(0))
    assert np.array_equal(scores, again)


def test_accuracy_f1():
    s = np.array([0.9, 0.6, 0.4, 0.2, 0.7])
    y = np.array([1, 0, 1, 0, 0])
    assert accuracy(s, y, 0.5) == pytest.approx(2 / 5)  # right: 0.9 (pos), 0.2 (neg)
    assert f1(s, y, 0.5) == pytest.approx(2 * 1 / (2 * 1 + 2 + 1))  # tp 1, fp 2, fn 1


def test_auc_hand_computed_with_ties():
    assert roc_auc(np.array([0.9, 0.8, 0.1]), np.array([1, 1, 0])) == 1.0
    assert roc_auc(np.array([0.1, 0.9]), np.array([1, 0])) == 0.0
    # pos {0.5, 0.8}, neg {0.5, 0.2}: pairs (0.5>0.5 tie 0.5), (0.5>0.2 1), (0.8>0.5 1), (0.8>0.2 1) -> 3.5/4
    assert roc_auc(np.array([0.5, 0.8, 0.5, 0.2]), np.array([1, 1, 0, 0])) == pytest.approx(0.875)


def test_source_and_absent():
    src = [np.array([[0.9, 0.1], [0.2, 0.8]]), np.array([[0.3, 0.7]]), None]
    assert source_accuracy(src, [1, 0, 0], [1, 0, 1]) == 0.5
    assert absent_rejection([np.array([0.1, 0.4]), np.array([0.6]), np.array([0.9])], [None, None, 0]) == 0.5


def test_mean_and_sample_std():
    m, s = mean_std([0.9, 0.8, 0.7])
    assert m == pytest.approx(0.8) and s == pytest.approx(0.1)


def test_trials_use_different_negatives_and_same_seed_same_metrics():
    rng = np.random.default_rng(1)
    liks = [rng.random(6) for _ in range(40)]
    targets = [int(rng.integers(6)) for _ in range(40)]
    sc = Scores(liks, [None] * 40)
    a = evaluate_scores(sc, targets, [None] * 40, gammas=[1, 5], trials=4, threshold=0.5)
    b = evaluate_scores(sc, targets, [None] * 40, gammas=[1, 5], trials=4, threshold=0.5)
    assert a == b
    vals = a["region"]["1"]["values"]
    assert len(set(vals)) > 1 and a["region"]["1"]["std"] > 0


def test_frechet_distance_of_gaussians_matches_the_closed_form():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(100_000, 3)) * [1, 2, 3]
    b = rng.normal(size=(100_000, 3)) * [2, 2, 1] + [1, 0, 0]
    # diagonal covariances: |mu_a - mu_b|^2 + sum (sd_a - sd_b)^2 = 1 + (1 + 0 + 4)
    assert frechet_distance(a, b) == pytest.approx(6.0, abs=0.1)
    assert frechet_distance(a, a) == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="same width"):
        frechet_distance(a, b[:, :2])
