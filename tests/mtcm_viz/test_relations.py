"""The relation reading: the logit of the candidates next to a relation's landmark is raised by weights fitted on a
split carved from training (one for "within reach of the landmark", one times how near it is: 1 where it is the
nearest neighbour), each landmark weighed by its share of the landmark phrase's likelihood, 0 wherever a reading
does not help there."""

from __future__ import annotations

import numpy as np
import pytest

from mtcm_viz.reliability.calibration import Calibration
from mtcm_viz.reliability.relations import MIN_RELATIONS, UNREAD, fit_relation_weights, read_relation, relation_mask


def test_the_reading_raises_only_the_candidates_next_to_the_landmark():
    p = np.array([0.6, 0.55, 0.1, 0.02], dtype=np.float32)
    near = np.array([[0, 0], [1, 1], [0, 0], [1, 0]], dtype=np.float32)  # #1 has the landmark nearest, #3 near
    read = read_relation(p, near, (1.0, 2.0))
    assert read[1] > read[0] > read[2] and read[3] > p[3]  # the near ones rise, past an unread rival
    assert read[[0, 2]] == pytest.approx(p[[0, 2]], abs=1e-6)  # the others keep the model's likelihood
    logit = lambda q: np.log(q / (1 - q))
    assert logit(read[1]) - logit(p[1]) == pytest.approx(3.0, abs=1e-4)  # both readings add up
    assert logit(read[3]) - logit(p[3]) == pytest.approx(1.0, abs=1e-4)
    assert read_relation(p, near, UNREAD) is p and read_relation(p, None, (2.0, 1.0)) is p


def test_the_mask_marks_what_lies_next_to_the_landmark_and_how_near():
    # the landmark #0 at the origin; #1 right beside it; #2 nearer #3 (20) than the landmark (24), but within
    # reach of it (1.5 times 20); #3 far from the landmark
    boxes = [(0, 0, 10, 10), (12, 0, 10, 10), (0, 24, 10, 10), (0, 44, 10, 10)]
    mask = relation_mask([0], boxes)
    assert mask[:, 0].tolist() == [0, 1, 1, 0]  # next to: all or nothing
    assert mask[:, 1] == pytest.approx([0, 1, (1.5 - 24 / 20) / 0.5, 0])  # nearness: 1 at the nearest neighbour
    # #1 and #2 about equally close to the landmark (12, 13), but #2's nearest neighbour is #3 (12)
    twins = [(0, 0, 10, 10), (12, 0, 10, 10), (0, -13, 10, 10), (0, -25, 10, 10)]
    near = relation_mask([0], twins)[:, 1]
    assert near[1] == 1 and near[2] == pytest.approx((1.5 - 13 / 12) / 0.5) and near[3] == 0  # not "#1 alone"


def test_the_shares_weigh_each_landmark_by_its_likelihood_and_keep_a_candidate_the_phrase_also_fits():
    # "the pink flask next to the white flask": the phrase finds the white flask #0 (0.6) and also the pink
    # flask #1 beside it (0.3), which is the target; #2 lies beside #1 alone, #3 and #4 far from both
    boxes = [(0, 0, 10, 10), (12, 0, 10, 10), (24, 0, 10, 10), (0, 60, 10, 10), (0, 72, 10, 10)]
    shares = np.array([0.6, 0.3, 0.0, 0.0, 0.0], dtype=np.float32)
    mask = relation_mask([0, 1], boxes, shares)
    assert relation_mask([0, 1], boxes)[1].tolist() == [0, 0]  # the set: a landmark is never raised
    assert mask[1].tolist() == [1, 1]  # the shares: #1's only other landmark is #0, its nearest neighbour
    assert mask[0].tolist() == [1, 1]  # the white flask counts #1 alone as its landmark, at #1's small share ...
    assert mask[2] == pytest.approx([1 / 3, 1 / 3])  # ... #2 lies next to #1, a third of the others' likelihood
    assert mask[3].tolist() == mask[4].tolist() == [0, 0]
    weights = (1.0, 2.0)
    p = np.full(5, 0.5, dtype=np.float32)
    read = read_relation(p, mask, weights)
    assert read[1] == read[0] > read[2] > read[3]  # the target rises as far as the landmark, past the far ones
    assert relation_mask([0], boxes, np.zeros(5, dtype=np.float32)).tolist() == [[0, 0]] * 5  # nothing found


def test_a_calibration_says_how_its_weights_read_the_landmarks():
    assert Calibration.from_dict(Calibration(a=1.1).to_dict()).landmark_weighing == "set"
    shares = Calibration(a=1.1, relation_weight=1.0, landmark_weighing="shares")
    assert Calibration.from_dict(shares.to_dict()) == shares
    older = {k: v for k, v in shares.to_dict().items() if k != "landmark_weighing"}
    assert Calibration.from_dict(older).landmark_weighing == "set"  # calibrated before the shares
    with pytest.raises(ValueError, match="landmark_weighing: expected one of shares, set"):
        Calibration.from_dict({**shares.to_dict(), "landmark_weighing": "soft"})


def tables(rng, n, *, points_at_target: bool, nearest: bool = False):
    """Relation instructions whose model cannot tell the target from a rival (both about 0.6); the landmark
    points at the target (``points_at_target``) or at a random other candidate. Without ``nearest``, the
    target and the rival both lie within reach of the landmark and only the target has it nearest; with it, the
    rival lies outside that reach."""
    liks, targets, near = [], [], []
    for _ in range(n):
        lik = rng.uniform(0.01, 0.1, size=6)
        t, rival = rng.choice(6, size=2, replace=False)
        lik[t], lik[rival] = rng.uniform(0.5, 0.7, size=2)
        mask = np.zeros((6, 2), dtype=np.float32)
        pointed = t if points_at_target else rng.choice([k for k in range(6) if k != t])
        mask[pointed] = 1
        if not nearest:
            mask[[t, rival], 0] = 1
        liks.append(lik.astype(np.float32))
        targets.append(int(t))
        near.append(mask)
    return liks, targets, near


def test_the_weights_are_fitted_where_the_landmark_tells_and_are_zero_where_it_misleads():
    rng = np.random.default_rng(0)
    w, info = fit_relation_weights(*tables(rng, 60, points_at_target=True))
    assert w[1] > 0 and info["relations"] == 60  # "within reach" fits both the target and the rival: nearness tells
    assert info["top1_read"] > 0.95 > 0.7 > info["top1_unread"] and info["nll_read"] < info["nll_unread"]
    assert info["weights"] == {"next to": w[0], "nearness": w[1]}
    w, info = fit_relation_weights(*tables(rng, 60, points_at_target=True, nearest=True))
    assert w[0] + w[1] > 0 and info["top1_read"] > 0.95  # where both readings tell, either weight does
    w, info = fit_relation_weights(*tables(rng, 60, points_at_target=False, nearest=True))
    assert w == UNREAD and info["nll_read"] == info["nll_unread"]
    liks, targets, near = tables(rng, MIN_RELATIONS - 1, points_at_target=True)
    w, info = fit_relation_weights(liks, targets, near)
    assert w == UNREAD and "fewer than" in info["note"]
    # instructions without a landmark, without a target, or with nothing next to it do not count
    none = [None] * len(liks)
    assert fit_relation_weights(liks + liks, targets + [None] * len(liks), near + none)[1]["relations"] == len(liks)


def test_the_weight_and_the_landmark_reader_are_stored_and_checked():
    reader = {"a": 1.2, "b": -0.3, "threshold": 0.4, "cut": 0.7, "relative": True}
    cal = Calibration(a=1.1, relation_weight=3.5, nearness_weight=2.0, landmark_reader=reader)
    again = Calibration.from_dict(cal.to_dict())
    assert again == cal and again.landmark_reading() == reader and again.relation_weights == (3.5, 2.0)
    assert Calibration(a=1.1).landmark_reading() == {
        "a": 1.1,
        "b": 0.0,
        "threshold": 0.5,
        "cut": None,
        "relative": False,
    }
    older = {k: v for k, v in cal.to_dict().items() if k not in ("relation_weight", "nearness_weight")}
    assert Calibration.from_dict(older).relation_weights == UNREAD  # checkpoints from before the reading
    for bad in (
        {"relation_weight": -1.0},
        {"relation_weight": "4"},
        {"nearness_weight": float("nan")},
        {"landmark_reader": {"a": 1.0}},
        {"landmark_reader": {**reader, "relative": "yes"}},
    ):
        with pytest.raises(ValueError, match="relation_weight|nearness_weight|landmark_reader"):
            Calibration.from_dict({**cal.to_dict(), **bad})
