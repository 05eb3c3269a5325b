"""The relation reading: the logit of the candidates next to a relation's landmark is raised by a weight fitted on
a split carved from training, 0 wherever reading does not help there."""

from __future__ import annotations

import numpy as np
import pytest

from mtcm_viz.reliability.calibration import Calibration
from mtcm_viz.reliability.relations import MIN_RELATIONS, fit_relation_weight, read_relation


def test_the_reading_raises_only_the_candidates_next_to_the_landmark():
    p = np.array([0.6, 0.55, 0.1, 0.02], dtype=np.float32)
    near = np.array([False, True, False, True])
    read = read_relation(p, near, 2.0)
    assert read[1] > read[0] > read[2] and read[3] > p[3]  # the near ones rise, past an unread rival
    assert read[[0, 2]] == pytest.approx(p[[0, 2]], abs=1e-6)  # the others keep the model's likelihood
    assert read_relation(p, near, 0.0) is p and read_relation(p, None, 2.0) is p


def tables(rng, n, *, points_at_target: bool):
    """Relation instructions whose model cannot tell the target from a rival (both about 0.6); the landmark
    points at the target (``points_at_target``) or at a random other candidate."""
    liks, targets, near = [], [], []
    for _ in range(n):
        lik = rng.uniform(0.01, 0.1, size=6)
        t, rival = rng.choice(6, size=2, replace=False)
        lik[t], lik[rival] = rng.uniform(0.5, 0.7, size=2)
        mask = np.zeros(6, dtype=bool)
        mask[t if points_at_target else rng.choice([k for k in range(6) if k != t])] = True
        liks.append(lik.astype(np.float32))
        targets.append(int(t))
        near.append(mask)
    return liks, targets, near


def test_the_weight_is_fitted_where_the_landmark_tells_and_is_zero_where_it_misleads():
    rng = np.random.default_rng(0)
    w, info = fit_relation_weight(*tables(rng, 60, points_at_target=True))
    assert w > 0 and info["relations"] == 60
    assert info["top1_read"] > 0.95 > 0.7 > info["top1_unread"] and info["nll_read"] < info["nll_unread"]
    w, info = fit_relation_weight(*tables(rng, 60, points_at_target=False))
    assert w == 0 and info["nll_read"] == info["nll_unread"]
    liks, targets, near = tables(rng, MIN_RELATIONS - 1, points_at_target=True)
    w, info = fit_relation_weight(liks, targets, near)
    assert w == 0 and "fewer than" in info["note"]
    # instructions without a landmark, without a target, or with nothing next to it do not count
    none = [None] * len(liks)
    assert fit_relation_weight(liks + liks, targets + [None] * len(liks), near + none)[1]["relations"] == len(liks)


def test_the_weight_and_the_landmark_reader_are_stored_and_checked():
    reader = {"a": 1.2, "b": -0.3, "threshold": 0.4, "cut": 0.7, "relative": True}
    cal = Calibration(a=1.1, relation_weight=3.5, landmark_reader=reader)
    again = Calibration.from_dict(cal.to_dict())
    assert again == cal and again.landmark_reading() == reader
    assert Calibration(a=1.1).landmark_reading() == {
        "a": 1.1,
        "b": 0.0,
        "threshold": 0.5,
        "cut": None,
        "relative": False,
    }
    assert (
        Calibration.from_dict({k: v for k, v in cal.to_dict().items() if k != "relation_weight"}).relation_weight == 0
    )
    for bad in (
        {"relation_weight": -1.0},
        {"relation_weight": "4"},
        {"landmark_reader": {"a": 1.0}},
        {"landmark_reader": {**reader, "relative": "yes"}},
    ):
        with pytest.raises(ValueError, match="relation_weight|landmark_reader"):
            Calibration.from_dict({**cal.to_dict(), **bad})
